"""The Eg-ac guide: encourager (Eq. 12), adoption-rate controller (setting 10, Fig. 6) and
HRLP reward transforms (Section 2.2 (b)). Each part is small and stateless where it can
be; :mod:`egac.algos.egac` composes them with the DDPG learner.

Observations are ``[p_a, ṗ_a, p_t]`` ``(n, 9)`` (see :mod:`egac.sim.env`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from egac.checks import check, check_finite
from egac.generators import load_generator_state
from egac.sim import kinematics as kin
from egac.sim.dynamics import wrap_angle
from egac.sim.obs import tracking_error


# ------------------------------------------------------------------------------ configs
@dataclass
class EncouragerConfig:
    """The encourager PD controller E(s) = θᴱ·[e, ė]ᵀ (Eq. 12)."""

    theta_e: list[float] = field(default_factory=lambda: [0.5, 0.05])
    """[Kp, Kd] (setting 5); ė(k) = e(k) − e(k−1) per control step, so Kd absorbs the period."""

    def validate(self, prefix: str = "algo.encourager") -> None:
        check_finite(self, prefix)
        check(len(self.theta_e) == 2, f"{prefix}.theta_e",
              f"must be [Kp, Kd], got {list(self.theta_e)}")
        check(all(g >= 0 for g in self.theta_e), f"{prefix}.theta_e",
              f"gains must be >= 0, got {list(self.theta_e)}")


ARC_SCHEDULES = ("hard", "linear")


@dataclass
class ARCConfig:
    """The adoption-rate controller (setting 10)."""

    eta_cap: float = 0.3
    """η_i are drawn uniformly in [0, eta_cap] per step, env and joint (setting 10: 30%)."""
    cutoff_step: int = 3000
    """η = 0 from this global step on (setting 10: t ≥ 3000)."""
    schedule: str = "hard"
    """hard: the paper's switch at cutoff_step; linear: the cap decays linearly to 0 there."""

    def validate(self, prefix: str = "algo.arc") -> None:
        check_finite(self, prefix)
        check(0.0 <= self.eta_cap <= 1.0, f"{prefix}.eta_cap",
              f"must be in [0, 1], got {self.eta_cap}")
        check(self.cutoff_step >= 0, f"{prefix}.cutoff_step",
              f"must be >= 0, got {self.cutoff_step}")
        check(self.schedule in ARC_SCHEDULES, f"{prefix}.schedule",
              f"must be one of {', '.join(ARC_SCHEDULES)}, got {self.schedule!r}")


HRLP_MODES = ("none", "asymmetric", "potential")


@dataclass
class HRLPConfig:
    """"Heavy rewards, light punishments" as an explicit reward transform (README "HRLP")."""

    mode: str = "none"
    """none: Eq. 35 alone (default); asymmetric: progress bonus; potential: γΦ(s′) − Φ(s)."""
    progress_gain: float = 2.0
    """asymmetric: bonus per metre the error shrinks in a step (the heavy reward)."""
    regress_gain: float = 0.5
    """asymmetric: penalty per metre the error grows in a step (the light punishment)."""
    potential_scale: float = 1.0
    """potential: Φ(s) = −potential_scale · ‖e(s)‖."""

    def validate(self, prefix: str = "algo.hrlp") -> None:
        check_finite(self, prefix)
        check(self.mode in HRLP_MODES, f"{prefix}.mode",
              f"must be one of {', '.join(HRLP_MODES)}, got {self.mode!r}")
        for k in ("progress_gain", "regress_gain", "potential_scale"):
            check(getattr(self, k) >= 0, f"{prefix}.{k}", f"must be >= 0, got {getattr(self, k)}")


# ---------------------------------------------------------------------------- encourager
class Encourager:
    """E(s) = Kp·e(k) + Kd·(e(k) − e(k−1)), clipped to ±bound (Eq. 12, setting 6).

    Keeps e(k−1) per env; an env's first step of an episode has ė = 0.
    """

    def __init__(self, cfg: EncouragerConfig, bound: float):
        self.kp, self.kd = (float(g) for g in cfg.theta_e)
        self.bound = float(bound)
        self._prev: Tensor | None = None
        self._fresh: Tensor | None = None

    def __call__(self, obs: Tensor) -> Tensor:
        """Act on ``obs (n, 9)`` and remember its error; ``(n, 3)``."""
        e = tracking_error(obs)
        if self._prev is None or self._prev.shape != e.shape:
            self._prev = e.clone()
            self._fresh = torch.zeros(e.shape[0], dtype=torch.bool, device=e.device)
        prev = torch.where(self._fresh.unsqueeze(-1), e, self._prev)
        a = self.action(e, e - prev)
        self._prev = e
        self._fresh = torch.zeros_like(self._fresh)
        return a

    def action(self, e: Tensor, e_dot: Tensor) -> Tensor:
        """The PD law on a given error and error difference, ``(..., 3)``."""
        return (self.kp * e + self.kd * e_dot).clamp(-self.bound, self.bound)

    def reset(self, done: Tensor) -> None:
        """Forget e(k−1) of the envs in ``done (n,)``."""
        if self._fresh is not None:
            self._fresh = self._fresh | done

    def state_dict(self) -> dict:
        return {"prev": self._prev, "fresh": self._fresh}

    def load_state_dict(self, sd: dict) -> None:
        self._prev, self._fresh = sd["prev"], sd["fresh"]


# ----------------------------------------------------------------------------------- ARC
def joint_blend(p_a: Tensor, a_mu: Tensor, a_e: Tensor, eta: Tensor, bound: float) -> Tensor:
    """The ARC blend of Fig. 6 / setting 10, ``(n, 3)``.

    IK the actor's and the encourager's commanded positions, blend joint by joint
    θᵢ = ηᵢθᵢᴱ + (1 − ηᵢ)θᵢᵘ (θ1 through its wrapped difference, so the turntable never
    blends the long way round), FK back and return the executed increment, clipped to the
    action bound. ``eta`` is ``(n, 5)``; η4, η5 blend the wrist, which does not move the
    tool point under setting 9. Differentiable in ``a_mu`` (the actor loss goes through it).
    """
    fallback = torch.atan2(p_a[..., 1], p_a[..., 0])
    th_mu, _ = kin.ik(p_a + a_mu, theta1_fallback=fallback)
    th_e, _ = kin.ik(p_a + a_e, theta1_fallback=fallback)
    diff = th_e - th_mu
    diff = torch.cat((wrap_angle(diff[..., :1]), diff[..., 1:]), -1)
    theta = th_mu + eta * diff
    return (kin.fk(theta) - p_a).clamp(-bound, bound)


class ARC:
    """Draws the adoption rates η ``(n, 5)`` and applies the schedule (setting 10)."""

    def __init__(self, cfg: ARCConfig, device: torch.device, seed: int):
        self.cap = float(cfg.eta_cap)
        self.cutoff = int(cfg.cutoff_step)
        self.linear = cfg.schedule == "linear"
        self.generator = torch.Generator(device=device)
        # A stream of its own, so the actor's exploration noise is the same with or
        # without the guide.
        self.generator.manual_seed(seed + 0x5EED)

    def cap_at(self, global_step: int) -> float:
        """The η cap in force at ``global_step``: 0 from the cutoff on, exactly."""
        if global_step >= self.cutoff or self.cap == 0.0:
            return 0.0
        if self.linear:
            return self.cap * (1.0 - global_step / self.cutoff)
        return self.cap

    def sample(self, n: int, cap: float, device: torch.device, dtype: torch.dtype) -> Tensor:
        """η uniform in [0, cap], ``(n, 5)``."""
        return cap * torch.rand(n, 5, generator=self.generator, device=device, dtype=dtype)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, sd: dict) -> None:
        load_generator_state(self.generator, sd["generator"], "ARC")


# ---------------------------------------------------------------------------------- HRLP
class HRLP:
    """Reward transforms applied to Eq. 35 before the transition is stored.

    - ``asymmetric``: r + k₊·max(Δ, 0) − k₋·max(−Δ, 0) with Δ = ‖e(s)‖ − ‖e(s′)‖ the
      progress of the step and k₊ > k₋. Beware: it can be farmed — oscillating around the
      target earns (k₊ − k₋)·|Δ| per back-and-forth (tests/test_guide.py shows it).
    - ``potential``: r + γΦ(s′) − Φ(s), Φ = −c·‖e‖, with Φ(s′) = 0 where the episode
      terminated. It telescopes along any trajectory, so it cannot change which policy is
      optimal (Ng et al. 1999).
    """

    def __init__(self, cfg: HRLPConfig, gamma: float):
        self.mode = cfg.mode
        self.k_plus, self.k_minus = float(cfg.progress_gain), float(cfg.regress_gain)
        self.scale = float(cfg.potential_scale)
        self.gamma = float(gamma)

    def potential(self, obs: Tensor) -> Tensor:
        return -self.scale * tracking_error(obs).norm(dim=-1)

    def __call__(self, obs: Tensor, next_obs: Tensor, reward: Tensor,
                 terminated: Tensor) -> Tensor:
        """Shaped reward ``(n,)`` for transitions ``obs → next_obs`` (true final obs)."""
        if self.mode == "none":
            return reward
        if self.mode == "asymmetric":
            progress = tracking_error(obs).norm(dim=-1) - tracking_error(next_obs).norm(dim=-1)
            return (reward + self.k_plus * progress.clamp_min(0.0)
                    - self.k_minus * (-progress).clamp_min(0.0))
        phi_next = torch.where(terminated, 0.0, self.potential(next_obs))
        return reward + self.gamma * phi_next - self.potential(obs)
