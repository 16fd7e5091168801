"""TD3 (Fujimoto et al. 2018), and the deterministic actor-critic update DDPG shares.

In: batched observations to act on, and replay mini-batches to learn from. Out: the
actions to execute, and detached metrics ``critic_loss`` and ``actor_loss``.

TD3 is DDPG (the paper's Eq. 6-11) with three changes, each a key of :class:`TD3Config`:

- clipped double Q: two critics; the TD target takes the smaller of the two target
  critics' values, and the actor loss uses the first critic (``TwinCritic.q1``);
- target policy smoothing: the target action is μ'(s') plus Gaussian noise of std
  ``target_policy_noise``·b, clipped to ±``target_noise_clip``·b, then to [−b, b];
- delayed updates: the actor and the targets take a step every ``policy_delay``-th update
  (the critics every update).

:class:`egac.algos.ddpg.DDPG` is this learner with one critic, no smoothing and delay 1, as
Stable-Baselines3 writes it: the update below is the only one either runs. An
:class:`ActionTransform` (Eg-ac's blend) maps μ(s) inside the actor loss for both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import torch
from torch import Tensor, nn

from egac.algos.base import OffPolicyConfig, OffPolicyLearner
from egac.algos.functional import detached, functional_call
from egac.buffer import Batch
from egac.checks import check
from egac.nets import Actor, Critic, TwinCritic


class ActionTransform(Protocol):
    """Maps the actor's μ(s) before the critic scores it in the actor loss (Eg-ac's blend).

    Split in two so that the update stays a pure function of tensors: whatever is random
    or depends on the step is drawn eagerly by :meth:`inputs`, the differentiable map is
    :meth:`__call__`.
    """

    def inputs(self, batch: Batch, global_step: int) -> tuple[Tensor, ...] | None:
        """Tensors the map needs for this update, or ``None`` for the identity."""
        ...

    def __call__(self, obs: Tensor, mu: Tensor, *inputs: Tensor) -> Tensor:
        """``(obs (B, obs_dim), mu (B, act_dim), *inputs) -> action (B, act_dim)``."""
        ...


NOISE_KINDS = ("uniform", "gaussian")


@dataclass
class DeterministicConfig(OffPolicyConfig):
    """The keys of a learner with a deterministic actor μ(s) and exploration noise g(t)."""

    noise: str = "uniform"
    """Exploration noise g(t): ``uniform`` in ±noise_scale (setting 7) or ``gaussian``."""
    noise_scale: float = 0.002
    """Half-width of the uniform noise (setting 7: 0.002, 4% of b), or the std of the
    Gaussian noise, in action units. The paper's value works; ±0.02 learns more reliably
    in short runs (README "Learning on the ARA task")."""

    def validate(self, prefix: str = "algo") -> None:
        super().validate(prefix)
        check(self.noise in NOISE_KINDS, f"{prefix}.noise",
              f"must be one of {', '.join(NOISE_KINDS)}, got {self.noise!r}")
        check(self.noise_scale >= 0, f"{prefix}.noise_scale",
              f"must be >= 0, got {self.noise_scale}")


@dataclass
class TD3Config(DeterministicConfig):
    """TD3 hyper-parameters (Hydra ``+algo=td3``): DDPG's, with Fujimoto et al.'s defaults
    for the three TD3 keys and the exploration noise (Gaussian, 0.1 of the action range)."""

    noise: str = "gaussian"
    """Exploration noise g(t): ``gaussian`` (Fujimoto et al.) or ``uniform``."""
    noise_scale: float = 0.005
    """Std of the Gaussian exploration noise in action units (0.1·b, Fujimoto et al.)."""
    policy_delay: int = 2
    """The actor and the targets step every ``policy_delay``-th update (Fujimoto: 2)."""
    target_policy_noise: float = 0.2
    """Std of the target smoothing noise, as a fraction of the action bound b (0.2)."""
    target_noise_clip: float = 0.5
    """The smoothing noise is clipped to ±target_noise_clip·b (0.5)."""
    q_bound: float | None = None
    """Critic output bound; null (default) for unbounded, as Fujimoto et al. and SB3."""

    def validate(self, prefix: str = "algo") -> None:
        super().validate(prefix)
        check(isinstance(self.policy_delay, int) and self.policy_delay >= 1,
              f"{prefix}.policy_delay", f"must be an int >= 1, got {self.policy_delay}")
        check(self.target_policy_noise >= 0, f"{prefix}.target_policy_noise",
              f"must be >= 0, got {self.target_policy_noise}")
        check(self.target_noise_clip >= 0, f"{prefix}.target_noise_clip",
              f"must be >= 0, got {self.target_noise_clip}")


class Variant(NamedTuple):
    """What sets TD3 apart from DDPG (module doc); DDPG is ``Variant(1, 1, 0.0, 0.0)``."""

    n_critics: int
    policy_delay: int
    target_policy_noise: float
    target_noise_clip: float


def min_q(q: Tensor | tuple[Tensor, ...]) -> Tensor:
    """A critic's value, or the smaller of twin critics' values (clipped double Q)."""
    return torch.minimum(q[0], q[1]) if isinstance(q, tuple) else q


@torch.no_grad()
def compute_q_target(actor_target: nn.Module, critic_target: nn.Module, batch: Batch,
                     gamma: float, smoothing: Tensor | None = None, clip: float = 0.0,
                     bound: float = 1.0) -> Tensor:
    """Eq. 6 with s_{i+1} (the paper prints s_i): y = r + γ(1 − d)·Q'(s', ã), ``(B,)``.

    ã = μ'(s'), or with target policy smoothing (``smoothing``, a Gaussian draw
    ``(B, act_dim)``) ã = clip(μ'(s') + clip(ε, −clip, clip), −b, b); with twin critics
    Q' is the smaller of the two. Only ``terminated`` (d) stops the bootstrap: a
    transition cut by the time limit Γ bootstraps from ``next_obs``, which the buffer
    holds as the true final observation, not the auto-reset one.
    """
    next_action = actor_target(batch.next_obs)
    if smoothing is not None:
        next_action = (next_action + smoothing.clamp(-clip, clip)).clamp(-bound, bound)
    q_next = min_q(critic_target(batch.next_obs, next_action))
    return batch.reward + gamma * (1.0 - batch.terminated) * q_next


def compute_loss_q(critic: Callable[[Tensor, Tensor], Tensor | tuple[Tensor, ...]],
                   batch: Batch, q_target: Tensor) -> Tensor:
    """Eq. 7: mean squared TD error (1/X) Σ (y_i − Q(s_i, a_i))², a 0-d tensor; with
    twin critics the sum of the two critics' (Fujimoto et al.'s and SB3's TD3)."""
    q = critic(batch.obs, batch.action)
    if not isinstance(q, tuple):
        return (q - q_target).pow(2).mean()
    return (q[0] - q_target).pow(2).mean() + (q[1] - q_target).pow(2).mean()


def compute_loss_pi(actor: Callable[[Tensor], Tensor], critic: Callable[[Tensor, Tensor], Tensor],
                    obs: Tensor, action_transform: ActionTransform | None = None,
                    transform_inputs: tuple[Tensor, ...] | None = None) -> Tensor:
    """Eq. 8-9: Loss_a = −(1/X) Σ Q(s_i, a_i) with a_i = μ(s_i), or transform(s_i, μ(s_i)).

    Minimising −Q is gradient ascent on Q; the gradient reaches θ^μ through a_i (and, for
    Eg-ac, through the ARC blend μ(s) ⊕ E(s) that ``action_transform`` applies when its
    ``transform_inputs`` are not ``None``). ``critic`` is the (first) critic.
    """
    action = actor(obs)
    if action_transform is not None and transform_inputs is not None:
        action = action_transform(obs, action, *transform_inputs)
    return -critic(obs, action).mean()


class TD3(OffPolicyLearner):
    """TD3 learner: deterministic actor μ, critic(s) Q, their targets μ', Q', and Adam.

    Args: as :class:`OffPolicyLearner`, and

        action_transform: see :func:`compute_loss_pi`; identity when ``None``. A public
            attribute, so a composing learner (Eg-ac) may set it after construction.

    Between updates the learner counts its updates (``policy_delay``) and keeps the last
    actor loss: an update without an actor step reports it again (0 before the first actor
    step), so ``actor_loss`` averages over the actor's own steps.
    """

    NAME = "TD3"

    def __init__(self, obs_dim: int, act_dim: int, action_bound: float,
                 cfg: DeterministicConfig | None = None, device: torch.device | str = "cpu",
                 seed: int = 0, action_transform: ActionTransform | None = None) -> None:
        cfg = cfg if cfg is not None else self.default_config()
        self.variant = self.variant_of(cfg)
        super().__init__(obs_dim, act_dim, action_bound, cfg, device, seed)
        self.action_transform = action_transform
        self._noise_uniform = cfg.noise == "uniform"
        self._noise_scale = float(cfg.noise_scale)
        v = self.variant
        self._smoothing_std = v.target_policy_noise * self.action_bound
        self._smoothing_clip = v.target_noise_clip * self.action_bound
        self.n_updates = 0
        self._last_actor_loss = torch.zeros((), device=self.device)

    @staticmethod
    def default_config() -> DeterministicConfig:
        return TD3Config()

    @staticmethod
    def variant_of(cfg: Any) -> Variant:
        """The TD3 keys of ``cfg``; :class:`egac.algos.ddpg.DDPG` fixes them."""
        return Variant(2, cfg.policy_delay, cfg.target_policy_noise, cfg.target_noise_clip)

    def build_networks(self) -> dict[str, nn.Module]:
        cfg = self.cfg
        actor = Actor(self.obs_dim, self.act_dim, cfg.actor_hidden, cfg.dropout,
                      self.action_bound, obs_scale=cfg.obs_scale)
        critic_cls = TwinCritic if self.variant.n_critics == 2 else Critic
        critic = critic_cls(self.obs_dim, self.act_dim, cfg.critic_state_hidden,
                            cfg.critic_action_hidden, cfg.critic_joint_hidden, cfg.dropout,
                            cfg.q_bound, action_scale=self.action_bound,
                            obs_scale=cfg.obs_scale)
        return {"actor": actor, "critic": critic}

    # ----------------------------------------------------------------------------- acting
    @torch.no_grad()
    def actor_action(self, obs: Tensor, explore: bool = True) -> Tensor:
        """``obs (n, obs_dim) -> (n, act_dim)``: μ(s) (eval mode), plus g(t) when exploring.

        Eq. 1's noise g(t): uniform in ±noise_scale (setting 7) or Gaussian; the noisy
        action is clipped to [−b, b]. No warm-up here: this is the actor alone.
        """
        mu = self.actor.act(obs)
        if not explore or self._noise_scale == 0.0:
            return mu
        if self._noise_uniform:
            u = torch.rand(mu.shape, generator=self.generator, device=mu.device, dtype=mu.dtype)
            noise = (2.0 * u - 1.0) * self._noise_scale
        else:
            noise = self._noise_scale * torch.randn(
                mu.shape, generator=self.generator, device=mu.device, dtype=mu.dtype)
        return (mu + noise).clamp_(-self.action_bound, self.action_bound)

    def policy_action(self, obs: Tensor, explore: bool = True) -> Tensor:
        return self.actor_action(obs, explore)

    # ---------------------------------------------------------------------------- learning
    def update_args(self, batch: Batch, global_step: int) -> tuple[Any, ...]:
        # Counted first, as Fujimoto et al. and SB3 do: with delay 2 the actor steps on
        # updates 2, 4, ... (delay 1, DDPG: every update).
        self.n_updates += 1
        actor_step = self.n_updates % self.variant.policy_delay == 0
        smoothing = None
        if self._smoothing_std > 0.0:
            smoothing = self._smoothing_std * torch.randn(
                batch.action.shape, generator=self.generator, device=self.device)
        tin = None
        if actor_step and self.action_transform is not None:
            tin = self.action_transform.inputs(batch, global_step)
        return (actor_step, batch.obs, batch.action, batch.reward, batch.next_obs,
                batch.terminated, smoothing, *(tin or ()))

    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        """One critic step (Eq. 6-7); every ``policy_delay``-th update also one actor step
        (Eq. 8-9) and one Polyak step (Eq. 10-11). Detached 0-d ``critic_loss`` and
        ``actor_loss`` (no host sync)."""
        metrics = super().update(batch, global_step)
        if "actor_loss" in metrics:
            self._last_actor_loss = metrics["actor_loss"]
        else:
            metrics["actor_loss"] = self._last_actor_loss
        return metrics

    def _update(self, actor_step: bool, obs: Tensor, action: Tensor, reward: Tensor,
                next_obs: Tensor, terminated: Tensor, smoothing: Tensor | None,
                *tin: Tensor) -> dict[str, Tensor]:
        """The update, a pure function of tensors (egac/algos/functional.py).

        ∇ by ``torch.func`` over ``functional_call`` of the online networks, Adam by
        :func:`~egac.algos.functional.adam_step`; ``actor_step`` (a Python bool: one graph
        each way) says whether the actor and the targets step too. Every network call goes
        through :meth:`mixed` (``algo.precision``).
        """
        batch = Batch(obs, action, reward, next_obs, terminated)
        q_target = compute_q_target(self.mixed(self.actor_target), self.mixed(self.critic_target),
                                    batch, self._gamma, smoothing, self._smoothing_clip,
                                    self.action_bound)
        loss_q = self.gradient_step("critic", lambda q: compute_loss_q(q, batch, q_target))
        if not actor_step:
            return {"critic_loss": loss_q}
        loss_pi = self.gradient_step("actor", lambda mu: compute_loss_pi(
            mu, self._first_critic(), obs, self.action_transform, tin or None))
        self.soft_update_targets()
        return {"critic_loss": loss_q, "actor_loss": loss_pi}

    def _first_critic(self) -> Callable[[Tensor, Tensor], Tensor]:
        """The critic as it is after its step, as a function; of twin critics the first,
        which alone scores the actor (Fujimoto et al.)."""
        if self.variant.n_critics == 1:
            return self.as_function("critic")
        current = detached(self.param_names["critic"], self.critic_opt.params)
        q1 = {n.removeprefix("q1."): p for n, p in current.items() if n.startswith("q1.")}
        return self.mixed(lambda obs, action: functional_call(self.critic.q1, q1, (obs, action)))

    # -------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """The base's state, the update count and the last actor loss (``policy_delay``)."""
        return super().state_dict() | {"n_updates": self.n_updates,
                                       "last_actor_loss": self._last_actor_loss}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        super().load_state_dict(sd)
        # Checkpoints written before TD3 existed hold neither; DDPG (delay 1) needs neither.
        self.n_updates = int(sd.get("n_updates", 0))
        self._last_actor_loss = sd.get("last_actor_loss",
                                       torch.zeros(())).to(self.device)
