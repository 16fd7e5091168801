"""A guide that composes with any off-policy learner: ``+algo=<ddpg|td3|sac> guide=<name>``.

:class:`Guided` holds a base learner (DDPG, TD3 or SAC, unchanged) and one guide strategy
that uses the encourager E(s) (Eq. 12, :mod:`egac.algos.guide`) to help it:

- ``arc`` (:class:`ArcGuide`, the paper's Eg-ac guide): the executed action is the ARC
  blend A = a^μ ⊕ a^E (Eq. 4, setting 10, Fig. 6) of the learner's exploring action and
  the encourager's, stored in the buffer; the actor loss goes through the blend while
  it is on (the base learner's ``action_transform`` hook). ``+algo=egac`` is DDPG with it.
- ``residual`` (:class:`ResidualGuide`, Silver et al. 2018; Johannink et al. 2019): the
  executed action is clip(a^E(s) + r(s)), r the learner's action, whose output layer
  starts at zero; the buffer stores r.
- ``jsrl`` (:class:`JSRLGuide`, Uchendu et al. 2022): the encourager acts for the first h
  steps of each episode, the learner after; h shrinks by a curriculum.
- ``demos`` (:class:`DemosGuide`, the buffer part of DDPGfD, Vecerik et al. 2017): the
  encourager's transitions fill the buffer before learning starts, then the learner acts
  alone.

Every guide also offers Eg-ac's HRLP reward transform (``algo.hrlp``, off by default).
The keys of a guide live under ``algo.`` for every learner (:class:`GuideConfig`; README
"Guides"), and a guide's key set on a learner or guide that does not use it is an error
naming it (:func:`check_guide`). The guide calls the base learner's ``act`` (or, for the
residual, its ``policy_action``) at every step whether or not its action is executed, so
the learner's draws from its generator are the same with any guide, and a guide that is
off (η cap 0, h = 0, no demos) leaves the run bit for bit its base learner's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from egac.algos.base import Learner, OffPolicyLearner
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
from egac.checks import ConfigError, check, check_finite
from egac.nets import Actor, SquashedGaussianActor
from egac.sim.obs import arm_position, tracking_error


# ------------------------------------------------------------------------------ configs
@dataclass
class ResidualConfig:
    """Residual policy learning (Silver et al. 2018, arXiv 1812.06298)."""

    random_warmup: bool = False
    """false: the residual policy (zero at first, plus the learner's exploration) acts from
    step 0, so the first episodes are the encourager's; true: the residual is uniform in
    ±b before ``learning_starts``, as the base learner's warm-up."""

    def validate(self, prefix: str = "algo.residual") -> None:
        check_finite(self, prefix)


@dataclass
class JSRLConfig:
    """Jump-start RL's curriculum (Uchendu et al. 2022, arXiv 2204.02372).

    Stage k = 0 … ``stages`` lets the encourager act for the first
    h_k = ⌊h0 · (stages − k) / stages⌋ steps of each episode. The stage advances when the
    mean return of the last ``window`` training episodes of the stage reaches the best
    such mean seen so far, within ``tolerance``·|best|.
    """

    h0: int = 256
    """Initial guide horizon h_0 in steps (Γ = 256, setting 2: the whole episode)."""
    stages: int = 8
    """Number of curriculum steps from h0 down to 0."""
    window: int = 20
    """Training episodes in the moving average of returns (filled afresh each stage)."""
    tolerance: float = 0.05
    """Advance when mean ≥ best − tolerance·|best|."""

    def validate(self, prefix: str = "algo.jsrl") -> None:
        check_finite(self, prefix)
        check(self.h0 >= 0, f"{prefix}.h0", f"must be >= 0, got {self.h0}")
        check(self.stages >= 1, f"{prefix}.stages", f"must be >= 1, got {self.stages}")
        check(self.window >= 1, f"{prefix}.window", f"must be >= 1, got {self.window}")
        check(self.tolerance >= 0, f"{prefix}.tolerance",
              f"must be >= 0, got {self.tolerance}")


@dataclass
class DemosConfig:
    """The encourager's transitions in the replay buffer before learning starts."""

    steps: int = 3000
    """Encourager transitions (summed over envs) stored first; updates start once the
    buffer holds max(``learning_starts``, ``steps``). Default: the 3000 global steps Eg-ac
    runs guided (``arc.cutoff_step``, setting 10)."""

    def validate(self, prefix: str = "algo.demos") -> None:
        check_finite(self, prefix)
        check(self.steps >= 0, f"{prefix}.steps", f"must be >= 0, got {self.steps}")


GUIDES = ("none", "arc", "residual", "jsrl", "demos")
"""The choices of ``guide=`` (``algo.guide``)."""
GUIDE_PARTS: dict[str, tuple[str, ...]] = {
    "none": (),
    "arc": ("encourager", "arc", "hrlp"),
    "residual": ("encourager", "residual", "hrlp"),
    "jsrl": ("encourager", "jsrl", "hrlp"),
    "demos": ("encourager", "demos", "hrlp"),
}
"""The config parts (``algo.<part>.*``) each guide reads."""


@dataclass
class GuideConfig:
    """A guide's keys. Hydra puts them beside the learner's own, under ``algo.``."""

    guide: str = "none"
    """Which guide (``guide=<name>`` on the command line): one of :data:`GUIDES`."""
    encourager: EncouragerConfig = field(default_factory=EncouragerConfig)
    arc: ARCConfig = field(default_factory=ARCConfig)
    hrlp: HRLPConfig = field(default_factory=HRLPConfig)
    residual: ResidualConfig = field(default_factory=ResidualConfig)
    jsrl: JSRLConfig = field(default_factory=JSRLConfig)
    demos: DemosConfig = field(default_factory=DemosConfig)


PART_NAMES = tuple(f.name for f in dataclasses.fields(GuideConfig) if f.name != "guide")


def guide_config_of(cfg: Any) -> GuideConfig:
    """The :class:`GuideConfig` inside a learner's (Hydra) config; a plain learner config
    without guide keys has guide ``none``."""
    return GuideConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(GuideConfig)
                          if hasattr(cfg, f.name)})


def check_guide(cfg: Any, algo: str, builtin: str = "none", prefix: str = "algo") -> None:
    """Raise :class:`ConfigError` for a bad guide, or a guide key the run does not use.

    ``builtin`` is the guide the learner ``algo`` always runs (``arc`` for ``egac``). The
    parts the chosen guide reads are validated; a key of any other part that differs from
    its default is an error naming the key and the guide that reads it.
    """
    g = guide_config_of(cfg)
    if not hasattr(cfg, "guide"):  # a learner config built in Python, without guide keys
        g.guide = builtin
    check(g.guide in GUIDES, f"{prefix}.guide",
          f"must be one of {', '.join(GUIDES)}, got {g.guide!r}")
    check(builtin == "none" or g.guide == builtin, "guide",
          f"+algo={algo} is DDPG with the {builtin} guide (the paper's Eg-ac), not "
          f"guide={g.guide}: for another guide use +algo=ddpg guide=<name>, for DDPG alone "
          "+algo=ddpg")
    used = GUIDE_PARTS[g.guide]
    for part in PART_NAMES:
        value = getattr(g, part)
        if part in used:
            value.validate(f"{prefix}.{part}")
            continue
        default = type(value)()
        for f in dataclasses.fields(value):
            if getattr(value, f.name) != getattr(default, f.name):
                readers = [k for k, parts in GUIDE_PARTS.items() if part in parts]
                runs = (f"has no guide (guide={g.guide})" if g.guide == "none"
                        else f"runs guide={g.guide}, which does not read it")
                raise ConfigError(
                    f"{prefix}.{part}.{f.name}: a key of guide={'|'.join(readers)}, but "
                    f"+algo={algo} {runs}; add guide={readers[0]} to use it "
                    "(README \"Guides\")")


# ------------------------------------------------------------------------------ strategies
class Guide:
    """One guide strategy over a base learner (the defaults: no guide at all)."""

    NAME: ClassVar[str] = "none"

    def __init__(self, base: OffPolicyLearner, encourager: Encourager) -> None:
        self.base, self.encourager = base, encourager

    def act(self, obs: Tensor, global_step: int, explore: bool) -> Tensor:
        """The action to execute ``(n, act_dim)``."""
        return self.base.act(obs, global_step, explore)

    def stored_action(self, executed: Tensor) -> Tensor:
        """What the buffer stores for the action just executed (by default: it)."""
        return executed

    def observe_reward(self, reward: Tensor) -> None:
        """The env's reward ``(n,)`` (Eq. 35) of the step just taken."""

    def on_episode_end(self, done: Tensor) -> None:
        self.encourager.reset(done)

    def eval_reset(self, done: Tensor) -> None:
        """Envs whose evaluation episode ended (``act(explore=False)``)."""

    @property
    def learning_starts(self) -> int:
        return self.base.cfg.learning_starts

    def act_metrics(self) -> dict[str, Tensor]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {"encourager": self.encourager.state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        # Checkpoints load onto the CPU; e(k-1) must live where the observations do.
        dev = self.base.device
        self.encourager.load_state_dict(
            {k: v.to(dev) if isinstance(v, Tensor) else v for k, v in sd["encourager"].items()})


class GuideBlend:
    """The blend μ(s) ⊕ E(s) inside the base learner's actor loss (an ``ActionTransform``).

    :meth:`inputs` draws what the blend needs for one update — the encourager's action on
    the replayed transition, with ė = e(s_{i+1}) − e(s_i), and η from the ARC's generator
    — or ``None`` once the guide is off (then the loss is exactly the base learner's).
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


class ArcGuide(Guide):
    """Eg-ac's guide (Eq. 4, setting 10): A = a^μ ⊕ a^E with η ≤ the cap, 0 from the cutoff.

    a^μ is what the base learner would execute (its warm-up action, DDPG's or TD3's μ(s) +
    g(t), SAC's sample); A is executed and stored. The actor loss scores Q(s, μ(s) ⊕ E(s))
    while the guide is on. For SAC the entropy term keeps log π of the policy's own sample
    a^μ: the blend is a state-dependent map of it whose density has no closed form
    (README "Guides").
    """

    NAME = "arc"

    def __init__(self, base: OffPolicyLearner, encourager: Encourager, arc: ARC) -> None:
        super().__init__(base, encourager)
        self.arc = arc
        self.bound = base.action_bound
        base.action_transform = GuideBlend(encourager, arc, self.bound)  # type: ignore[attr-defined]
        self._eta_sum = torch.zeros((), device=base.device)
        self._share_sum = torch.zeros((), device=base.device)
        self._count = 0

    def act(self, obs: Tensor, global_step: int, explore: bool) -> Tensor:
        """Not exploring (evaluation), the learner acts alone and the encourager's memory
        of e(k−1) is left untouched, so evaluating mid-training does not disturb training."""
        if not explore:
            return self.base.act(obs, global_step, False)
        a_mu = self.base.act(obs, global_step, explore)
        a_e = self.encourager(obs)  # keeps e(k) for ė at the next step in every case
        cap = self.arc.cap_at(global_step)
        if cap == 0.0:
            return a_mu
        eta = self.arc.sample(obs.shape[0], cap, obs.device, obs.dtype)
        with torch.no_grad():
            a = joint_blend(arm_position(obs), a_mu, a_e, eta, self.bound)
        # Share of the executed action that came from the encourager: the coordinate of A
        # on the segment a^μ → a^E (0: the actor's, 1: the encourager's).
        d = a_e - a_mu
        share = ((a - a_mu) * d).sum(-1) / (d * d).sum(-1).clamp_min(1e-12)
        self._eta_sum += eta.mean()
        self._share_sum += share.clamp(0.0, 1.0).mean()
        self._count += 1
        return a

    def act_metrics(self) -> dict[str, Tensor]:
        """``guide/eta_mean`` and ``guide/encourager_share`` since the last call (0 when off)."""
        n = max(self._count, 1)
        out = {"guide/eta_mean": (self._eta_sum / n).detach(),
               "guide/encourager_share": (self._share_sum / n).detach()}
        self._eta_sum = torch.zeros((), device=self.base.device)
        self._share_sum = torch.zeros((), device=self.base.device)
        self._count = 0
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"arc": self.arc.state_dict(), **super().state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.arc.load_state_dict(sd["arc"])
        super().load_state_dict(sd)


def zero_output_layer(base: OffPolicyLearner) -> None:
    """Set the actor's output to zero for every state: the deterministic actor's last
    layer (and its target copy's), or SAC's mean head (its σ head, the exploration, as is)."""
    heads: list[nn.Linear] = []
    actor = base.actor  # type: ignore[attr-defined]
    if isinstance(actor, Actor):
        heads = [actor.head]
        target = getattr(base, "actor_target", None)
        if target is not None:
            heads.append(target.head)
    elif isinstance(actor, SquashedGaussianActor):
        heads = [actor.mean]
    else:
        raise TypeError(f"residual guide: no output layer known on {type(actor).__name__}")
    with torch.no_grad():
        for head in heads:
            head.weight.zero_()
            head.bias.zero_()


class ResidualGuide(Guide):
    """Residual policy learning: A = clip(a^E(s) + r(s), −b, b), r the learner's action.

    r's output layer starts at zero (:func:`zero_output_layer`), so at first A is the
    encourager's action plus the learner's exploration. The buffer and the critic see r,
    what the learner chose: the encourager is then part of the environment the residual
    acts in (Silver et al. 2018, §3), the base learner's update runs unchanged, and its TD
    target's next action μ'(s') is a residual too. Storing A instead would need a^E(s′) at
    update time, which depends on e(k−1) the buffer does not hold. Evaluation
    (``explore=False``) executes a^E + r with an encourager of its own.
    """

    NAME = "residual"

    def __init__(self, base: OffPolicyLearner, encourager: Encourager,
                 cfg: ResidualConfig) -> None:
        super().__init__(base, encourager)
        zero_output_layer(base)
        self.random_warmup = cfg.random_warmup
        self.eval_encourager = Encourager(EncouragerConfig([encourager.kp, encourager.kd]),
                                          encourager.bound)
        self._last: Tensor | None = None

    def act(self, obs: Tensor, global_step: int, explore: bool) -> Tensor:
        if not explore:
            r = self.base.policy_action(obs, False)
            return (self.eval_encourager(obs) + r).clamp(-self.base.action_bound,
                                                          self.base.action_bound)
        r = (self.base.act(obs, global_step, True) if self.random_warmup
             else self.base.policy_action(obs, True))
        self._last = r
        return (self.encourager(obs) + r).clamp(-self.base.action_bound,
                                                self.base.action_bound)

    def stored_action(self, executed: Tensor) -> Tensor:
        assert self._last is not None, "stored_action before act"
        return self._last

    def eval_reset(self, done: Tensor) -> None:
        self.eval_encourager.reset(done)


class JSRLGuide(Guide):
    """Jump-start RL: the encourager acts for the first h steps of each episode, the
    learner (its own ``act``, warm-up included) for the rest; every executed action is
    stored. h follows :class:`JSRLConfig`'s curriculum; all of it is tensors on the device,
    per env where it is per env (steps into the episode, returns so far), so the loop
    reads nothing back. Evaluation (``explore=False``) is the learner alone.
    """

    NAME = "jsrl"

    def __init__(self, base: OffPolicyLearner, encourager: Encourager,
                 cfg: JSRLConfig) -> None:
        super().__init__(base, encourager)
        self.h0, self.stages, self.window = cfg.h0, cfg.stages, cfg.window
        self.tolerance = float(cfg.tolerance)
        dev = base.device
        self.stage = torch.zeros((), dtype=torch.long, device=dev)
        self.best = torch.zeros((), device=dev)
        self.has_best = torch.zeros((), dtype=torch.bool, device=dev)
        """Whether a window has been full yet (``best`` is its best mean)."""
        self.returns = torch.zeros(cfg.window, device=dev)
        """The last ``window`` episode returns of the stage (a ring)."""
        self.count = torch.zeros((), dtype=torch.long, device=dev)
        """Episodes that ended in this stage."""
        self.t: Tensor | None = None
        """Steps taken in each env's episode ``(n,)``."""
        self.ret: Tensor | None = None
        """Each env's return so far ``(n,)``."""
        self._guided = torch.zeros((), device=dev)
        self._steps = 0

    def horizon(self) -> Tensor:
        """h of the current stage, a 0-d long tensor: ⌊h0 · (stages − k) / stages⌋."""
        return (self.h0 * (self.stages - self.stage)) // self.stages

    def _fresh(self, n: int, like: Tensor) -> None:
        if self.t is None or self.t.shape[0] != n:
            self.t = torch.zeros(n, dtype=torch.long, device=like.device)
            self.ret = torch.zeros(n, device=like.device)

    def act(self, obs: Tensor, global_step: int, explore: bool) -> Tensor:
        a = self.base.act(obs, global_step, explore)
        if not explore or self.h0 == 0:
            return a
        self._fresh(obs.shape[0], obs)
        assert self.t is not None
        guide_on = self.t < self.horizon()
        self._guided += guide_on.float().mean()
        self._steps += 1
        return torch.where(guide_on.unsqueeze(-1), self.encourager(obs), a)

    def observe_reward(self, reward: Tensor) -> None:
        if self.h0 == 0:
            return
        self._fresh(reward.shape[0], reward)
        assert self.ret is not None
        self.ret = self.ret + reward

    def on_episode_end(self, done: Tensor) -> None:
        super().on_episode_end(done)
        if self.h0 == 0:
            return
        self._fresh(done.shape[0], done)
        assert self.t is not None and self.ret is not None
        w = self.window
        # The returns of the episodes just ended go into the ring in env order; envs still
        # running write to a spare slot w that is dropped (a scatter, no host sync).
        k = done.long()
        pos = (self.count + torch.cumsum(k, 0) - 1) % w
        ring = torch.cat((self.returns, self.returns.new_zeros(1)))
        ring.scatter_(0, torch.where(done, pos, w), self.ret)
        self.returns = ring[:w]
        self.count = self.count + k.sum()
        full = self.count >= w
        mean = self.returns.mean()
        best = torch.where(self.has_best, torch.maximum(self.best, mean), mean)
        self.best = torch.where(full, best, self.best)
        self.has_best = self.has_best | full
        advance = (full & (mean >= self.best - self.tolerance * self.best.abs())
                   & (self.stage < self.stages))
        self.stage = self.stage + advance.long()
        self.count = torch.where(advance, 0, self.count)
        self.t = torch.where(done, 0, self.t + 1)
        self.ret = torch.where(done, 0.0, self.ret)

    def act_metrics(self) -> dict[str, Tensor]:
        """``guide/jsrl_horizon`` (h now) and ``guide/encourager_share`` (the share of env
        steps the encourager acted since the last call)."""
        out = {"guide/jsrl_horizon": self.horizon().float(),
               "guide/encourager_share": self._guided / max(self._steps, 1)}
        self._guided = torch.zeros((), device=self.base.device)
        self._steps = 0
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"jsrl": {"stage": self.stage, "best": self.best, "has_best": self.has_best,
                         "returns": self.returns,
                         "count": self.count, "t": self.t, "ret": self.ret},
                **super().state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        super().load_state_dict(sd)
        dev = self.base.device
        for k, v in sd["jsrl"].items():
            setattr(self, k, v.to(dev) if isinstance(v, Tensor) else v)


class DemosGuide(Guide):
    """Demonstrations in the buffer: the encourager acts alone for the first
    ``demos.steps`` transitions (the last iteration's envs split exactly at the count),
    updates start once the buffer holds max(``learning_starts``, ``demos.steps``), then
    the learner acts alone. The base learner's ``act`` runs all along, so its warm-up
    draws are those of the base run."""

    NAME = "demos"

    def __init__(self, base: OffPolicyLearner, encourager: Encourager,
                 cfg: DemosConfig) -> None:
        super().__init__(base, encourager)
        self.steps = cfg.steps
        self._demos = torch.zeros((), dtype=torch.long, device=base.device)

    def act(self, obs: Tensor, global_step: int, explore: bool) -> Tensor:
        a = self.base.act(obs, global_step, explore)
        if not explore or global_step >= self.steps:
            return a
        demo = torch.arange(obs.shape[0], device=obs.device) < self.steps - global_step
        self._demos += demo.sum()
        return torch.where(demo.unsqueeze(-1), self.encourager(obs), a)

    @property
    def learning_starts(self) -> int:
        return max(self.base.cfg.learning_starts, self.steps)

    @property
    def demo_transitions(self) -> Tensor:
        """Encourager transitions executed so far (0-d)."""
        return self._demos

    def act_metrics(self) -> dict[str, Tensor]:
        return {"guide/demo_transitions": self._demos.float()}

    def state_dict(self) -> dict[str, Any]:
        return {"demos": self._demos, **super().state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        super().load_state_dict(sd)
        self._demos = sd["demos"].to(self.base.device)


def make_guide(base: OffPolicyLearner, cfg: GuideConfig, seed: int) -> Guide:
    """The :class:`Guide` of ``cfg.guide`` over ``base``; ``seed`` seeds the ARC's stream."""
    enc = Encourager(cfg.encourager, base.action_bound)
    if cfg.guide == "arc":
        return ArcGuide(base, enc, ARC(cfg.arc, base.device, seed))
    if cfg.guide == "residual":
        return ResidualGuide(base, enc, cfg.residual)
    if cfg.guide == "jsrl":
        return JSRLGuide(base, enc, cfg.jsrl)
    if cfg.guide == "demos":
        return DemosGuide(base, enc, cfg.demos)
    raise ValueError(f"no guide {cfg.guide!r}: one of {', '.join(GUIDES[1:])}")


# ------------------------------------------------------------------------------ the learner
class Guided(Learner):
    """A base learner with a guide: the :class:`Learner` protocol over both.

    ``act``, ``stored_action`` (what the trainer puts in the buffer), ``on_episode_end``
    and ``learning_starts`` are the guide's; ``update`` is the base learner's (through the
    guide's ``action_transform`` where it sets one); ``transform_reward`` is HRLP (the guide
    sees the env's own reward first). A checkpoint holds the base learner's state under
    its name (``ddpg``, ``td3``, ``sac``) beside the guide's.
    """

    ARA_ONLY = ("its guide reads the arm and target positions out of the ARA's observation "
                "(p_a, ṗ_a, p_t), and the encourager commands the ARA's end effector")
    """Why a guided learner trains on the ARA only: the config refuses another env."""

    def __init__(self, base: OffPolicyLearner, guide: Guide, hrlp: HRLP) -> None:
        self.base, self.guide, self.hrlp = base, guide, hrlp
        self.cfg = base.cfg
        self.device = base.device
        self.action_bound = base.action_bound
        self.base_key = base.NAME.lower()

    @classmethod
    def build(cls, base_cls: Callable[..., OffPolicyLearner], obs_dim: int, act_dim: int,
              action_bound: float, cfg: Any, guide: GuideConfig,
              device: torch.device | str = "cpu", seed: int = 0) -> Guided:
        """``base_cls(obs_dim, act_dim, action_bound, cfg, device, seed)`` with the guide
        ``guide`` (HRLP with the base's γ)."""
        base = base_cls(obs_dim, act_dim, action_bound, cfg, device, seed)
        return cls(base, make_guide(base, guide, seed), HRLP(guide.hrlp, base.cfg.gamma))

    # ------------------------------------------------------------------------- acting
    def act(self, obs: Tensor, global_step: int, explore: bool = True) -> Tensor:
        return self.guide.act(obs, global_step, explore)

    def stored_action(self, executed: Tensor) -> Tensor:
        """The action the buffer stores for ``executed`` (the residual's r; else itself)."""
        return self.guide.stored_action(executed)

    def on_episode_end(self, done: Tensor) -> None:
        self.guide.on_episode_end(done)

    def eval_reset(self, done: Tensor) -> None:
        """Evaluation episodes that ended (the residual's evaluation encourager)."""
        self.guide.eval_reset(done)

    def transform_reward(self, obs: Tensor, next_obs: Tensor, reward: Tensor,
                         terminated: Tensor) -> Tensor:
        """HRLP (``algo.hrlp.mode``) on Eq. 35's reward before it is stored."""
        self.guide.observe_reward(reward)
        return self.hrlp(obs, next_obs, reward, terminated)

    @property
    def learning_starts(self) -> int:
        """Buffer size from which updates run (the demos guide's may exceed the base's)."""
        return self.guide.learning_starts

    def act_metrics(self) -> dict[str, Tensor]:
        return self.base.act_metrics() | self.guide.act_metrics()

    # ----------------------------------------------------------------------- learning
    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        return self.base.update(batch, global_step)

    @property
    def compile_seconds(self) -> float | None:
        return self.base.compile_seconds

    # --------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        return {self.base_key: self.base.state_dict(), **self.guide.state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.base.load_state_dict(sd[self.base_key])
        self.guide.load_state_dict(sd)
