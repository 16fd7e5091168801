"""Eg-ac (the paper's Algorithm 1): DDPG with the encouraging guide (``+algo=egac``).

Eg-ac is :class:`egac.algos.ddpg.DDPG` composed with the ``arc`` guide of
:mod:`egac.algos.guided` (``+algo=ddpg guide=arc`` computes the same, bit for bit):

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

import torch

from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.guide import ARC, HRLP, ARCConfig, Encourager, EncouragerConfig, HRLPConfig
from egac.algos.guided import ArcGuide, GuideBlend, Guided

__all__ = ["EgAC", "EgACConfig", "GuideBlend"]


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


class EgAC(Guided):
    """Eg-ac learner: :class:`Guided` over DDPG with :class:`ArcGuide`; same constructor as
    :class:`DDPG`. ``ddpg``, ``encourager``, ``arc`` and ``hrlp`` name its parts (the
    population learner, egac/population/learner.py, batches them)."""

    ARA_ONLY = ("its guide reads the arm and target positions out of the ARA's observation "
                "(p_a, ṗ_a, p_t), blends actions through the arm's inverse kinematics and "
                "shapes the ARA's Eq. 35 reward")
    """Why Eg-ac trains on the ARA only: the config refuses another ``env.kind`` with it."""

    guide: ArcGuide

    def __init__(self, obs_dim: int, act_dim: int, action_bound: float,
                 cfg: EgACConfig | None = None, device: torch.device | str = "cpu",
                 seed: int = 0) -> None:
        cfg = cfg if cfg is not None else EgACConfig()
        cfg.validate()
        ddpg = DDPG(obs_dim, act_dim, action_bound, cfg, device, seed)
        guide = ArcGuide(ddpg, Encourager(cfg.encourager, action_bound),
                         ARC(cfg.arc, ddpg.device, seed))
        super().__init__(ddpg, guide, HRLP(cfg.hrlp, cfg.gamma))

    @property
    def ddpg(self) -> DDPG:
        return self.base  # type: ignore[return-value]

    @property
    def encourager(self) -> Encourager:
        return self.guide.encourager

    @property
    def arc(self) -> ARC:
        return self.guide.arc
