"""Eg-ac (the paper's Algorithm 1): DDPG with an encouraging guide.

Eg-ac *composes* :class:`egac.algos.ddpg.DDPG` with the parts of :mod:`egac.algos.guide`:

- acting (Eq. 4, Fig. 6): the actor's noisy action a^μ and the encourager's a^E (Eq. 12)
  are blended joint by joint with adoption rates η ≤ ``arc.eta_cap`` drawn per step, env
  and joint; the executed blend A = a^μ ⊕ a^E is what the replay buffer stores. From
  ``arc.cutoff_step`` on, η = 0 and Eg-ac acts exactly as DDPG.
- learning: DDPG's update, with the actor loss (Eq. 8-9) taken through the blend
  μ(s) ⊕ E(s) (``action_transform``) while the guide is on. In the update E(s_i) uses
  ė = e(s_{i+1}) − e(s_i) — "the pre and post state values" of the replayed transition.
- rewards: the HRLP transform (``hrlp.mode``) shapes Eq. 35 before storage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from egac.algos.base import Learner
from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.guide import (
    ARC,
    HRLP,
    ARCConfig,
    Encourager,
    EncouragerConfig,
    HRLPConfig,
    joint_blend,
)
from egac.buffer import Batch
from egac.sim.obs import arm_position, tracking_error


@dataclass
class EgACConfig(DDPGConfig):
    """DDPG's hyper-parameters plus the guide's (Hydra ``+algo=egac``)."""

    encourager: EncouragerConfig = field(default_factory=EncouragerConfig)
    arc: ARCConfig = field(default_factory=ARCConfig)
    hrlp: HRLPConfig = field(default_factory=HRLPConfig)

    def validate(self, prefix: str = "algo") -> None:
        super().validate(prefix)
        self.encourager.validate(f"{prefix}.encourager")
        self.arc.validate(f"{prefix}.arc")
        self.hrlp.validate(f"{prefix}.hrlp")


class GuideBlend:
    """The blend μ(s) ⊕ E(s) inside DDPG's actor loss (an :class:`ActionTransform`).

    :meth:`inputs` draws what the blend needs for one update — the encourager's action on
    the replayed transition, with ė = e(s_{i+1}) − e(s_i), and η from the ARC's generator
    — or ``None`` once the guide is off (then the loss is exactly DDPG's).
    """

    def __init__(self, encourager: Encourager, arc: ARC, bound: float):
        self.encourager, self.arc, self.bound = encourager, arc, float(bound)

    def inputs(self, batch: Batch, global_step: int) -> tuple[Tensor, Tensor] | None:
        cap = self.arc.cap_at(global_step)
        if cap == 0.0:
            return None
        e = tracking_error(batch.obs)
        a_e = self.encourager.action(e, tracking_error(batch.next_obs) - e)
        eta = self.arc.sample(batch.obs.shape[0], cap, batch.obs.device, batch.obs.dtype)
        return a_e, eta

    def __call__(self, obs: Tensor, mu: Tensor, a_e: Tensor, eta: Tensor) -> Tensor:
        return joint_blend(arm_position(obs), mu, a_e, eta, self.bound)


class EgAC(Learner):
    """Eg-ac learner; same constructor and protocol as :class:`DDPG`."""

    ARA_ONLY = ("its guide reads the arm and target positions out of the ARA's observation "
                "(p_a, ṗ_a, p_t), blends actions through the arm's inverse kinematics and "
                "shapes the ARA's Eq. 35 reward")
    """Why Eg-ac trains on the ARA only: the config refuses another ``env.kind`` with it."""

    def __init__(self, obs_dim: int, act_dim: int, action_bound: float,
                 cfg: EgACConfig | None = None, device: torch.device | str = "cpu",
                 seed: int = 0) -> None:
        cfg = cfg if cfg is not None else EgACConfig()
        cfg.validate()
        self.cfg = cfg
        self.ddpg = DDPG(obs_dim, act_dim, action_bound, cfg, device, seed)
        self.device = self.ddpg.device
        self.action_bound = float(action_bound)
        self.encourager = Encourager(cfg.encourager, action_bound)
        self.arc = ARC(cfg.arc, self.device, seed)
        self.hrlp = HRLP(cfg.hrlp, cfg.gamma)
        self.ddpg.action_transform = GuideBlend(self.encourager, self.arc, self.action_bound)
        self._eta_sum = torch.zeros((), device=self.device)
        self._share_sum = torch.zeros((), device=self.device)
        self._count = 0

    # ------------------------------------------------------------------------- acting
    def act(self, obs: Tensor, global_step: int, explore: bool = True) -> Tensor:
        """``(n, 9) -> (n, 3)``: the executed action A = a^μ ⊕ a^E (Eq. 4).

        Not exploring (evaluation), Eg-ac acts with its actor alone and leaves the
        encourager's memory of e(k−1) untouched, so evaluating mid-training does not
        disturb the next training step.
        """
        if not explore:
            return self.ddpg.act(obs, global_step, False)
        a_mu = self.ddpg.act(obs, global_step, explore)
        a_e = self.encourager(obs)  # keeps e(k) for ė at the next step in every case
        cap = self.arc.cap_at(global_step)
        if cap == 0.0:
            return a_mu
        eta = self.arc.sample(obs.shape[0], cap, obs.device, obs.dtype)
        with torch.no_grad():
            a = joint_blend(arm_position(obs), a_mu, a_e, eta, self.action_bound)
        self._record(eta, a, a_mu, a_e)
        return a

    def _record(self, eta: Tensor, a: Tensor, a_mu: Tensor, a_e: Tensor) -> None:
        # Share of the executed action that came from the encourager: the coordinate of A
        # on the segment a^μ → a^E (0: the actor's, 1: the encourager's).
        d = a_e - a_mu
        share = ((a - a_mu) * d).sum(-1) / (d * d).sum(-1).clamp_min(1e-12)
        self._eta_sum += eta.mean()
        self._share_sum += share.clamp(0.0, 1.0).mean()
        self._count += 1

    def act_metrics(self) -> dict[str, Tensor]:
        """``guide/eta_mean`` and ``guide/encourager_share`` since the last call (0 when off)."""
        n = max(self._count, 1)
        out = {"guide/eta_mean": (self._eta_sum / n).detach(),
               "guide/encourager_share": (self._share_sum / n).detach()}
        self._eta_sum = torch.zeros((), device=self.device)
        self._share_sum = torch.zeros((), device=self.device)
        self._count = 0
        return out

    def on_episode_end(self, done: Tensor) -> None:
        self.encourager.reset(done)

    def transform_reward(self, obs: Tensor, next_obs: Tensor, reward: Tensor,
                         terminated: Tensor) -> Tensor:
        """HRLP (``algo.hrlp.mode``) on Eq. 35's reward before it is stored."""
        return self.hrlp(obs, next_obs, reward, terminated)

    # ----------------------------------------------------------------------- learning
    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        """DDPG's update (Eq. 6-11) with the actor loss through the blend while it is on."""
        return self.ddpg.update(batch, global_step)

    @property
    def compile_seconds(self) -> float | None:
        return self.ddpg.compile_seconds

    # --------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        return {"ddpg": self.ddpg.state_dict(), "arc": self.arc.state_dict(),
                "encourager": self.encourager.state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.ddpg.load_state_dict(sd["ddpg"])
        self.arc.load_state_dict(sd["arc"])
        # Checkpoints load onto the CPU; e(k-1) must live where the observations do.
        self.encourager.load_state_dict(
            {k: v.to(self.device) if isinstance(v, Tensor) else v
             for k, v in sd["encourager"].items()})
