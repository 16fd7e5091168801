"""DDPG (Lillicrap et al. 2015): the paper's Algorithm 1 without the ARC guide.

In: batched observations to act on, and replay mini-batches to learn from. Out: the
actions to execute, and detached loss metrics. The losses are the small named functions
below, one per equation; :class:`DDPG` wires them to optimisers.

Eg-ac composes this class rather than copying it (``egac/algos/egac.py``):

- acting: :meth:`DDPG.actor_action` gives the actor's noisy action μ(s) + g(t) alone, which
  Eg-ac blends with its encourager before execution;
- learning: an :class:`ActionTransform`, when set, maps μ(s) inside
  :func:`compute_loss_pi`, so the actor loss (Eq. 8-9) differentiates through the blend.

With ``algo.compile`` (default on) the update runs as one compiled graph
(:mod:`egac.algos.fast`): the same losses and Adam, to rounding, several times fewer
kernel launches.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import torch
from torch import Tensor, nn
from torch.func import functional_call, grad_and_value

from egac.algos import fast
from egac.algos.base import (
    Learner,
    check,
    check_widths,
    make_target,
    seeded_init,
    soft_update,
    validate_common,
)
from egac.buffer import Batch
from egac.nets import Actor, Critic


class ActionTransform(Protocol):
    """Maps the actor's μ(s) before the critic scores it in the actor loss (Eg-ac's blend).

    Split in two so that the compiled update stays a pure function of tensors: whatever
    is random or depends on the step is drawn eagerly by :meth:`inputs`, the
    differentiable map is :meth:`__call__`.
    """

    def inputs(self, batch: Batch, global_step: int) -> tuple[Tensor, ...] | None:
        """Tensors the map needs for this update, or ``None`` for the identity."""
        ...

    def __call__(self, obs: Tensor, mu: Tensor, *inputs: Tensor) -> Tensor:
        """``(obs (B, obs_dim), mu (B, act_dim), *inputs) -> action (B, act_dim)``."""
        ...


NOISE_KINDS = ("uniform", "gaussian")


@dataclass
class DDPGConfig:
    """DDPG hyper-parameters (Hydra group ``algo``).

    Defaults are the paper's settings 4, 6, 7 except ``dropout`` (0, not 0.5); the paper
    gives no warm-up (``learning_starts``) or input scale (``obs_scale``). Each says why.
    """

    lr_actor: float = 1e-3
    """Adam learning rate of the actor (setting 4: 0.001)."""
    lr_critic: float = 1e-3
    """Adam learning rate of the critic (setting 4: 0.001)."""
    gamma: float = 0.99
    """Discount factor γ (setting 4)."""
    tau: float = 0.005
    """Soft target-update rate τ, the ζ of Eq. 10-11 (the paper gives no value)."""
    batch_size: int = 100
    """Mini-batch size X (setting 4)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (more than the N = 20000 training steps)."""
    learning_starts: int = 1000
    """Steps of uniform random actions before the actor acts and updates begin. The paper
    gives none (SB3's default is 100); with 100 the actor follows ∂Q/∂a before the critic
    has learned it and heads away from the target (README "Learning on the ARA task")."""
    noise: str = "uniform"
    """Exploration noise g(t): ``uniform`` in ±noise_scale (setting 7) or ``gaussian``."""
    noise_scale: float = 0.002
    """Half-width of the uniform noise (setting 7: 0.002, 4% of b), or the std of the
    Gaussian noise. The paper's value works; ±0.02 learns more reliably in short runs
    (README "Learning on the ARA task")."""
    actor_hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    """Actor hidden widths (three fully connected layers, Section 3.2)."""
    critic_state_hidden: list[int] = field(default_factory=lambda: [256, 256])
    """Critic layers for the state alone, before the join (Fig. 5)."""
    critic_action_hidden: list[int] = field(default_factory=lambda: [256, 256])
    """Critic layers for the action alone, before the join (Fig. 5)."""
    critic_joint_hidden: list[int] = field(default_factory=lambda: [256])
    """Critic layers after concatenating both branches ("the last hidden layer")."""
    dropout: float = 0.0
    """Dropout rate in all hidden layers. The paper's 0.5 ("ignoring half of the feature
    detectors") switches off every ReLU of the critic's action branch within a few hundred
    updates, so ∂Q/∂a = 0 and the actor stops learning: the default is 0 (README
    "Learning on the ARA task")."""
    q_bound: float | None = 10.0
    """Critic output bound, Q ∈ (−q_bound, q_bound) (setting 6); null for unbounded. A
    policy that never reaches the target is worth about −25, beyond the bound; one that
    learns stays within −3, and short runs never came near it."""
    obs_scale: float = 0.1
    """Length scale [m] of the network inputs: actor and critic see obs / obs_scale, so
    positions and velocities of the 0.35 m arm are O(1), as the critic's actions are
    (not in the paper; README "Learning on the ARA task")."""
    compile: bool = True
    """Run each update as one ``torch.compile`` d graph (egac/algos/fast.py): the same
    arithmetic to rounding, a one-off compile of some seconds, falls back to eager with a
    warning if compiling fails."""

    def validate(self, prefix: str = "algo") -> None:
        """Raise ``ValueError("<prefix>.<key>: ...")`` for the first bad value."""
        validate_common(self, prefix)
        check(self.noise in NOISE_KINDS, f"{prefix}.noise",
              f"must be one of {', '.join(NOISE_KINDS)}, got {self.noise!r}")
        check(self.noise_scale >= 0, f"{prefix}.noise_scale",
              f"must be >= 0, got {self.noise_scale}")
        check(self.obs_scale > 0, f"{prefix}.obs_scale", f"must be > 0, got {self.obs_scale}")
        check_widths(self.actor_hidden, f"{prefix}.actor_hidden")


@torch.no_grad()
def compute_q_target(actor_target: nn.Module, critic_target: nn.Module, batch: Batch,
                     gamma: float) -> Tensor:
    """Eq. 6 with s_{i+1} (the paper prints s_i): y = r + γ(1 − d)·Q'(s', μ'(s')), ``(B,)``.

    Only ``terminated`` (d) stops the bootstrap. A transition cut by the time limit Γ
    bootstraps from ``next_obs``, which the buffer holds as the true final observation,
    not the auto-reset one: the episode was stopped, not finished.
    """
    q_next = critic_target(batch.next_obs, actor_target(batch.next_obs))
    return batch.reward + gamma * (1.0 - batch.terminated) * q_next


def compute_loss_q(critic: Callable[[Tensor, Tensor], Tensor], batch: Batch,
                   q_target: Tensor) -> Tensor:
    """Eq. 7: mean squared TD error (1/X) Σ (y_i − Q(s_i, a_i))², a 0-d tensor."""
    return (critic(batch.obs, batch.action) - q_target).pow(2).mean()


def compute_loss_pi(actor: Callable[[Tensor], Tensor], critic: Callable[[Tensor, Tensor], Tensor],
                    obs: Tensor, action_transform: ActionTransform | None = None,
                    transform_inputs: tuple[Tensor, ...] | None = None) -> Tensor:
    """Eq. 8-9: Loss_a = −(1/X) Σ Q(s_i, a_i) with a_i = μ(s_i), or transform(s_i, μ(s_i)).

    Minimising −Q is gradient ascent on Q; the gradient reaches θ^μ through a_i (and, for
    Eg-ac, through the ARC blend μ(s) ⊕ E(s) that ``action_transform`` applies when its
    ``transform_inputs`` are not ``None``).
    """
    action = actor(obs)
    if action_transform is not None and transform_inputs is not None:
        action = action_transform(obs, action, *transform_inputs)
    return -critic(obs, action).mean()


class DDPG(Learner):
    """DDPG learner: deterministic actor μ, critic Q, their targets μ', Q', and Adam.

    Args:
        obs_dim, act_dim: sizes of observations and actions.
        action_bound: b, actions lie in [−b, b] (setting 6: 0.05).
        cfg: hyper-parameters (validated here).
        device: where networks, optimiser state and the noise generator live.
        seed: seeds the network initialisation (see :func:`seeded_init`) and the
            exploration-noise generator. Dropout draws from the global RNG, which the
            trainer seeds and checkpoints.
        action_transform: see :func:`compute_loss_pi`; identity when ``None``. A public
            attribute, so a composing learner may set it after construction.

    Modes (see :mod:`egac.nets`): the actor acts in eval mode; μ' and Q' stay in eval mode;
    μ and Q are in train mode during :meth:`update`.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        action_bound: float,
        cfg: DDPGConfig | None = None,
        device: torch.device | str = "cpu",
        seed: int = 0,
        action_transform: ActionTransform | None = None,
    ) -> None:
        cfg = cfg if cfg is not None else DDPGConfig()
        cfg.validate()
        self.cfg = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.action_bound = float(action_bound)
        self.device = torch.device(device)
        self.action_transform = action_transform
        with seeded_init(seed):
            self.actor = Actor(obs_dim, act_dim, cfg.actor_hidden, cfg.dropout,
                               self.action_bound, obs_scale=cfg.obs_scale)
            self.critic = Critic(obs_dim, act_dim, cfg.critic_state_hidden,
                                 cfg.critic_action_hidden, cfg.critic_joint_hidden,
                                 cfg.dropout, cfg.q_bound, action_scale=self.action_bound,
                                 obs_scale=cfg.obs_scale)
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.actor_target = make_target(self.actor)
        self.critic_target = make_target(self.critic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)

        # Read once, outside the hot path.
        self._gamma, self._tau = cfg.gamma, cfg.tau
        self._learning_starts = cfg.learning_starts
        self._noise_uniform = cfg.noise == "uniform"
        self._noise_scale = cfg.noise_scale
        self._actor_params = list(self.actor.parameters())
        self._param_names = ([n for n, _ in self.actor.named_parameters()],
                             [n for n, _ in self.critic.named_parameters()])
        self._online_params = [*self.actor.parameters(), *self.critic.parameters()]
        self._target_params = [*self.actor_target.parameters(),
                               *self.critic_target.parameters()]
        self._step: fast.CompiledStep | None = (
            fast.CompiledStep(self._functional_update, self._eager_update, "DDPG update")
            if cfg.compile else None)
        self._adam: tuple[fast.AdamView, fast.AdamView] | None = None  # built lazily

    @property
    def compile_seconds(self) -> float | None:
        """Wall time of the first compiled update (None before it, or when eager)."""
        return None if self._step is None else self._step.compile_seconds

    # ----------------------------------------------------------------------------- acting
    @torch.no_grad()
    def random_action(self, n: int) -> Tensor:
        """``(n, act_dim)`` uniform in [−b, b] from the learner's generator (warm-up)."""
        u = torch.rand(n, self.act_dim, generator=self.generator, device=self.device)
        return (2.0 * u - 1.0) * self.action_bound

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

    def act(self, obs: Tensor, global_step: int, explore: bool = True) -> Tensor:
        """The action to execute: uniform random while exploring before ``learning_starts``
        (as SB3 does), else :meth:`actor_action`. ``(n, obs_dim) -> (n, act_dim)``."""
        if explore and global_step < self._learning_starts:
            return self.random_action(obs.shape[0])
        return self.actor_action(obs, explore)

    # ---------------------------------------------------------------------------- learning
    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        """One critic step (Eq. 6-7), one actor step (Eq. 8-9), one Polyak step (Eq. 10-11).

        Returns detached 0-d tensors ``critic_loss`` and ``actor_loss`` (no host sync).
        """
        fast.mode(self.actor, True)
        fast.mode(self.critic, True)
        tin = (self.action_transform.inputs(batch, global_step)
               if self.action_transform is not None else None)
        args = (batch.obs, batch.action, batch.reward, batch.next_obs, batch.terminated,
                *(tin or ()))
        if self._step is None:
            loss_q, loss_pi = self._eager_update(*args)
        else:
            if self._adam is None:
                self._adam = (fast.AdamView(self.actor_opt), fast.AdamView(self.critic_opt))
            loss_q, loss_pi = self._step(*args)
        return {"critic_loss": loss_q, "actor_loss": loss_pi}

    def _eager_update(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor,
                      terminated: Tensor, *tin: Tensor) -> tuple[Tensor, Tensor]:
        """The update with autograd and ``torch.optim.Adam``; (critic loss, actor loss)."""
        batch = Batch(obs, action, reward, next_obs, terminated)
        q_target = compute_q_target(self.actor_target, self.critic_target, batch, self._gamma)
        loss_q = compute_loss_q(self.critic, batch, q_target)
        self.critic_opt.zero_grad(set_to_none=True)
        loss_q.backward()
        self.critic_opt.step()

        loss_pi = compute_loss_pi(self.actor, self.critic, obs, self.action_transform,
                                  tin or None)
        self.actor_opt.zero_grad(set_to_none=True)
        # Gradients for θ^μ only: the critic is differentiated through, not updated.
        loss_pi.backward(inputs=self._actor_params)
        self.actor_opt.step()

        soft_update(self._target_params, self._online_params, self._tau)
        return loss_q.detach(), loss_pi.detach()

    def _functional_update(self, obs: Tensor, action: Tensor, reward: Tensor,
                           next_obs: Tensor, terminated: Tensor,
                           *tin: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`_eager_update` as a pure function, compiled whole by :mod:`egac.algos.fast`.

        The same equations: ∇ by ``torch.func`` over ``functional_call`` of the online
        networks, Adam by :func:`egac.algos.fast.adam_step` on the optimisers' own state.
        """
        assert self._adam is not None
        actor_adam, critic_adam = self._adam
        actor_state, critic_state = actor_adam.tensors(), critic_adam.tensors()
        batch = Batch(obs, action, reward, next_obs, terminated)
        a_names, c_names = self._param_names
        q_target = compute_q_target(self.actor_target, self.critic_target, batch, self._gamma)

        def loss_q(cparams: dict[str, Tensor]) -> Tensor:
            return compute_loss_q(lambda o, a: functional_call(self.critic, cparams, (o, a)),
                                  batch, q_target)

        cparams = fast.detached(c_names, critic_state[0])
        grads_q, value_q = grad_and_value(loss_q)(cparams)
        fast.adam_step(critic_adam, critic_state, [grads_q[n] for n in c_names])

        def loss_pi(aparams: dict[str, Tensor], cparams: dict[str, Tensor]) -> Tensor:
            return compute_loss_pi(
                lambda o: functional_call(self.actor, aparams, (o,)),
                lambda o, a: functional_call(self.critic, cparams, (o, a)),
                obs, self.action_transform, tin or None)

        aparams = fast.detached(a_names, actor_state[0])
        cparams = fast.detached(c_names, critic_state[0])
        grads_pi, value_pi = grad_and_value(loss_pi)(aparams, cparams)
        fast.adam_step(actor_adam, actor_state, [grads_pi[n] for n in a_names])
        soft_update(self._target_params, self._online_params, self._tau)
        return value_q.detach(), value_pi.detach()

    # -------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Networks, targets, optimisers and the noise generator's state."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.actor.load_state_dict(sd["actor"])
        self.critic.load_state_dict(sd["critic"])
        self.actor_target.load_state_dict(sd["actor_target"])
        self.critic_target.load_state_dict(sd["critic_target"])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        self.critic_opt.load_state_dict(sd["critic_opt"])
        self._adam = None  # load_state_dict replaced the optimisers' state tensors
        self.generator.set_state(sd["generator"].cpu())
