"""SAC (Haarnoja et al. 2018, 2019): twin critics, squashed Gaussian policy, tuned α.

In: batched observations to act on, and replay mini-batches to learn from. Out: the
actions to execute, and detached metrics ``critic_loss``, ``actor_loss``, ``ent_coef``
(and ``ent_coef_loss`` when α is tuned). The update follows Stable-Baselines3's order
(the paper's SAC baseline was SB3's): α step, critic step, actor step, Polyak step.

Entropy is measured in the normalised action space [−1, 1]^d, as in SB3 and the SAC
papers, so ``target_entropy = −act_dim`` keeps its usual meaning. The actor returns the
log-density of the *scaled* action a ∈ (−b, b)^d, which is larger by −d·log b (≈ +9 for
b = 0.05, d = 3); :class:`SAC` adds d·log b back. Without this the default target entropy
(−3) would exceed the largest entropy a policy on (−0.05, 0.05)³ can have (3·log 0.1 ≈
−6.9), and α would grow without bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn
from torch.func import functional_call, grad_and_value, vjp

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
from egac.nets import SquashedGaussianActor, TwinCritic


@dataclass
class SACConfig:
    """SAC hyper-parameters (Hydra group ``algo``); shared ones as for DDPG (settings 4, 6)."""

    lr_actor: float = 1e-3
    """Adam learning rate of the policy (setting 4: 0.001)."""
    lr_critic: float = 1e-3
    """Adam learning rate of both critics (setting 4: 0.001)."""
    lr_ent_coef: float = 1e-3
    """Adam learning rate of log α (when ``ent_coef`` is auto)."""
    gamma: float = 0.99
    """Discount factor γ (setting 4)."""
    tau: float = 0.005
    """Soft target-update rate τ of the critics (SB3's default)."""
    batch_size: int = 100
    """Mini-batch size X (setting 4)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions."""
    learning_starts: int = 1000
    """Steps of uniform random actions before the policy acts and updates begin (as DDPG's,
    so the learners are compared on the same warm-up)."""
    ent_coef: str | float = "auto"
    """Entropy coefficient α: ``auto`` (tuned on log α) or a fixed positive number."""
    ent_coef_init: float = 0.1
    """Initial α when tuned. SB3's 1.0 suits rewards of order 1; Eq. 35's are a few tenths
    of a metre per step against an entropy of up to 3·log 2 ≈ 2 nats, so α = 1 buys
    entropy at ten times the reward for the first thousands of updates and a 3000-step run
    learns nothing (README "Learning on the ARA task")."""
    target_entropy: str | float = "auto"
    """Entropy target of the α tuning, in the normalised action space; ``auto`` = −act_dim."""
    actor_hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    """Policy hidden widths (three layers, like the DDPG actor)."""
    critic_state_hidden: list[int] = field(default_factory=lambda: [256, 256])
    """Each critic's state-only layers (Fig. 5, as DDPG)."""
    critic_action_hidden: list[int] = field(default_factory=lambda: [256, 256])
    """Each critic's action-only layers."""
    critic_joint_hidden: list[int] = field(default_factory=lambda: [256])
    """Each critic's layers after the join."""
    dropout: float = 0.0
    """Dropout rate in all hidden layers (SB3's SAC has none)."""
    q_bound: float | None = None
    """Critic output bound; null (default) for unbounded: soft Q values include −α·log π."""
    obs_scale: float = 0.1
    """Length scale [m] of the network inputs, as DDPG's ``obs_scale``."""
    compile: bool = True
    """Run each update as one compiled graph, as DDPG's ``compile``."""

    def validate(self, prefix: str = "algo") -> None:
        """Raise ``ValueError("<prefix>.<key>: ...")`` for the first bad value."""
        validate_common(self, prefix)
        check(self.lr_ent_coef > 0, f"{prefix}.lr_ent_coef",
              f"must be > 0, got {self.lr_ent_coef}")
        check(self.ent_coef == "auto" or (_is_number(self.ent_coef) and self.ent_coef > 0),
              f"{prefix}.ent_coef", f"must be 'auto' or a number > 0, got {self.ent_coef!r}")
        check(self.ent_coef_init > 0, f"{prefix}.ent_coef_init",
              f"must be > 0, got {self.ent_coef_init}")
        check(self.obs_scale > 0, f"{prefix}.obs_scale", f"must be > 0, got {self.obs_scale}")
        check(self.target_entropy == "auto" or _is_number(self.target_entropy),
              f"{prefix}.target_entropy",
              f"must be 'auto' or a number, got {self.target_entropy!r}")
        check_widths(self.actor_hidden, f"{prefix}.actor_hidden")


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def compute_loss_ent_coef(log_ent_coef: Tensor, log_prob: Tensor, target_entropy: float) -> Tensor:
    """Temperature loss −log α · (log π(a|s) + H̄), minimised when E[−log π] = H̄."""
    return -(log_ent_coef * (log_prob.detach() + target_entropy)).mean()


@torch.no_grad()
def compute_q_target(actor: nn.Module, critic_target: nn.Module, batch: Batch, gamma: float,
                     ent_coef: Tensor, log_scale: float,
                     generator: torch.Generator | None, eps: Tensor | None = None) -> Tensor:
    """Soft TD target y = r + γ(1 − d)(min_k Q'_k(s', a') − α log π(a'|s')), a' ~ π(s').

    SAC has no target policy: a' comes from the online policy. As in DDPG, only
    ``terminated`` stops the bootstrap; truncated transitions bootstrap from the true
    final observation. ``(B,)``. ``eps``: the policy's normal draw for a', if drawn already.
    """
    next_action, next_log_prob = actor(batch.next_obs, generator=generator, eps=eps)
    q1, q2 = critic_target(batch.next_obs, next_action)
    soft_q = torch.minimum(q1, q2) - ent_coef * (next_log_prob + log_scale)
    return batch.reward + gamma * (1.0 - batch.terminated) * soft_q


def compute_loss_q(critic: Callable[[Tensor, Tensor], tuple[Tensor, Tensor]], batch: Batch,
                   q_target: Tensor) -> Tensor:
    """Mean of the two critics' squared TD errors (comparable to DDPG's Eq. 7)."""
    q1, q2 = critic(batch.obs, batch.action)
    return 0.5 * ((q1 - q_target).pow(2).mean() + (q2 - q_target).pow(2).mean())


def compute_loss_pi(critic: Callable[[Tensor, Tensor], tuple[Tensor, Tensor]], obs: Tensor,
                    action: Tensor, log_prob: Tensor,
                    ent_coef: Tensor) -> Tensor:
    """Policy loss E[α log π(a|s) − min_k Q_k(s, a)], a = reparameterised sample of π(s)."""
    q1, q2 = critic(obs, action)
    return (ent_coef * log_prob - torch.minimum(q1, q2)).mean()


class SAC(Learner):
    """SAC learner: squashed Gaussian policy π, twin critics Q₁, Q₂ and their targets.

    Args:
        obs_dim, act_dim: sizes of observations and actions.
        action_bound: b, actions lie in (−b, b).
        cfg: hyper-parameters (validated here).
        device: where networks, optimiser state and the generator live.
        seed: seeds the network initialisation and the generator that draws the policy's
            samples, both when acting and in updates (reparameterisation noise).

    Modes (see :mod:`egac.nets`): π acts in eval mode; the target critics stay in eval
    mode; π and the critics are in train mode during :meth:`update` (π also draws the
    target's a' there, since SAC has no target policy). With the default dropout 0 the
    modes give the same outputs.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        action_bound: float,
        cfg: SACConfig | None = None,
        device: torch.device | str = "cpu",
        seed: int = 0,
    ) -> None:
        cfg = cfg if cfg is not None else SACConfig()
        cfg.validate()
        self.cfg = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.action_bound = float(action_bound)
        self.device = torch.device(device)
        with seeded_init(seed):
            self.actor = SquashedGaussianActor(obs_dim, act_dim, cfg.actor_hidden, cfg.dropout,
                                               self.action_bound, obs_scale=cfg.obs_scale)
            self.critic = TwinCritic(obs_dim, act_dim, cfg.critic_state_hidden,
                                     cfg.critic_action_hidden, cfg.critic_joint_hidden,
                                     cfg.dropout, cfg.q_bound, action_scale=self.action_bound,
                                     obs_scale=cfg.obs_scale)
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.critic_target = make_target(self.critic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic)

        self.auto_ent_coef = cfg.ent_coef == "auto"
        init = cfg.ent_coef_init if self.auto_ent_coef else float(cfg.ent_coef)
        self.log_ent_coef = torch.tensor(math.log(init), device=self.device,
                                         requires_grad=self.auto_ent_coef)
        self.ent_coef_opt = (torch.optim.Adam([self.log_ent_coef], lr=cfg.lr_ent_coef)
                             if self.auto_ent_coef else None)
        self.target_entropy = (-float(act_dim) if cfg.target_entropy == "auto"
                               else float(cfg.target_entropy))
        # log π of the scaled action + d·log b = log π in the normalised space (module doc).
        self._log_scale = act_dim * math.log(self.action_bound)

        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self._gamma, self._tau = cfg.gamma, cfg.tau
        self._learning_starts = cfg.learning_starts
        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critic.parameters())
        self._target_params = list(self.critic_target.parameters())
        self._param_names = ([n for n, _ in self.actor.named_parameters()],
                             [n for n, _ in self.critic.named_parameters()])
        self._step: fast.CompiledStep | None = (
            fast.CompiledStep(self._functional_update, self._eager_update, "SAC update")
            if cfg.compile else None)
        self._adam: tuple[fast.AdamView, ...] | None = None  # built lazily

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
    def act(self, obs: Tensor, global_step: int, explore: bool = True) -> Tensor:
        """``(n, obs_dim) -> (n, act_dim)``: uniform random while exploring before
        ``learning_starts``, then a sample of π(s) (explore) or b·tanh(mean) (not)."""
        if explore and global_step < self._learning_starts:
            return self.random_action(obs.shape[0])
        return self.actor.act(obs, deterministic=not explore, generator=self.generator)

    # ---------------------------------------------------------------------------- learning
    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        """One α, critic, actor and Polyak step; detached 0-d metrics (no host sync)."""
        fast.mode(self.actor, True)
        fast.mode(self.critic, True)
        args = (batch.obs, batch.action, batch.reward, batch.next_obs, batch.terminated)
        if self._step is None:
            return self._eager_update(*args)
        if self._adam is None:
            opts = [self.actor_opt, self.critic_opt]
            if self.ent_coef_opt is not None:
                opts.append(self.ent_coef_opt)
            self._adam = tuple(fast.AdamView(o) for o in opts)
        # The policy's two normal draws, in the order the eager update makes them: π(s)
        # for the actor and α losses, then a' ~ π(s') for the target.
        shape = batch.action.shape
        eps_pi = torch.randn(shape, generator=self.generator, device=self.device)
        eps_next = torch.randn(shape, generator=self.generator, device=self.device)
        return self._step(*args, eps_pi, eps_next)

    def _eager_update(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor,
                      terminated: Tensor, eps_pi: Tensor | None = None,
                      eps_next: Tensor | None = None) -> dict[str, Tensor]:
        """The update with autograd and ``torch.optim.Adam``."""
        batch = Batch(obs, action, reward, next_obs, terminated)
        action_pi, log_prob_pi = self.actor(obs, generator=self.generator, eps=eps_pi)
        log_prob_pi = log_prob_pi + self._log_scale

        metrics: dict[str, Tensor] = {}
        ent_coef = self.log_ent_coef.detach().exp()
        if self.ent_coef_opt is not None:
            loss_ent = compute_loss_ent_coef(self.log_ent_coef, log_prob_pi,
                                             self.target_entropy)
            self.ent_coef_opt.zero_grad(set_to_none=True)
            loss_ent.backward()
            self.ent_coef_opt.step()
            metrics["ent_coef_loss"] = loss_ent.detach()

        q_target = compute_q_target(self.actor, self.critic_target, batch, self._gamma,
                                    ent_coef, self._log_scale, self.generator, eps_next)
        loss_q = compute_loss_q(self.critic, batch, q_target)
        self.critic_opt.zero_grad(set_to_none=True)
        loss_q.backward(inputs=self._critic_params)
        self.critic_opt.step()

        loss_pi = compute_loss_pi(self.critic, obs, action_pi, log_prob_pi, ent_coef)
        self.actor_opt.zero_grad(set_to_none=True)
        loss_pi.backward(inputs=self._actor_params)
        self.actor_opt.step()

        soft_update(self._target_params, self._critic_params, self._tau)
        metrics.update(critic_loss=loss_q.detach(), actor_loss=loss_pi.detach(),
                       ent_coef=ent_coef)
        return metrics

    def _functional_update(self, obs: Tensor, action: Tensor, reward: Tensor,
                           next_obs: Tensor, terminated: Tensor, eps_pi: Tensor,
                           eps_next: Tensor) -> dict[str, Tensor]:
        """:meth:`_eager_update` as a pure function, compiled whole (egac/algos/fast.py).

        π(s) is evaluated once, before the critic step, as in eager mode: its vector-
        Jacobian product carries the actor loss's gradient back after the critic step.
        """
        assert self._adam is not None
        views = self._adam
        states = [v.tensors() for v in views]
        batch = Batch(obs, action, reward, next_obs, terminated)
        a_names, c_names = self._param_names
        aparams = fast.detached(a_names, states[0][0])

        def policy(ap: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
            return functional_call(self.actor, ap, (obs,), {"eps": eps_pi})

        (action_pi, log_prob_raw), policy_vjp = vjp(policy, aparams)
        log_prob_pi = log_prob_raw + self._log_scale

        metrics: dict[str, Tensor] = {}
        ent_coef = self.log_ent_coef.detach().exp()
        if self.ent_coef_opt is not None:
            log_alpha = states[2][0][0]
            g_ent, loss_ent = grad_and_value(compute_loss_ent_coef)(
                log_alpha.detach(), log_prob_pi.detach(), self.target_entropy)
            fast.adam_step(views[2], states[2], [g_ent])
            metrics["ent_coef_loss"] = loss_ent.detach()

        with torch.no_grad():
            q_target = compute_q_target(
                lambda o, generator, eps: functional_call(self.actor, aparams, (o,),
                                                          {"eps": eps}),
                self.critic_target, batch, self._gamma, ent_coef, self._log_scale, None,
                eps_next)

        def loss_q(cp: dict[str, Tensor]) -> Tensor:
            return compute_loss_q(lambda o, a: functional_call(self.critic, cp, (o, a)),
                                  batch, q_target)

        cparams = fast.detached(c_names, states[1][0])
        grads_q, value_q = grad_and_value(loss_q)(cparams)
        fast.adam_step(views[1], states[1], [grads_q[n] for n in c_names])

        cparams = fast.detached(c_names, states[1][0])

        def loss_pi(a: Tensor, lp: Tensor) -> Tensor:
            return compute_loss_pi(lambda o, x: functional_call(self.critic, cparams, (o, x)),
                                   obs, a, lp + self._log_scale, ent_coef)

        (g_action, g_log_prob), value_pi = grad_and_value(loss_pi, argnums=(0, 1))(
            action_pi.detach(), log_prob_raw.detach())
        (grads_pi,) = policy_vjp((g_action, g_log_prob))
        fast.adam_step(views[0], states[0], [grads_pi[n] for n in a_names])

        soft_update(self._target_params, self._critic_params, self._tau)
        metrics.update(critic_loss=value_q.detach(), actor_loss=value_pi.detach(),
                       ent_coef=ent_coef)
        return metrics

    # -------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Networks, target critics, optimisers, log α and the generator's state."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "log_ent_coef": self.log_ent_coef.detach().clone(),
            "ent_coef_opt": (self.ent_coef_opt.state_dict()
                             if self.ent_coef_opt is not None else None),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.actor.load_state_dict(sd["actor"])
        self.critic.load_state_dict(sd["critic"])
        self.critic_target.load_state_dict(sd["critic_target"])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        self.critic_opt.load_state_dict(sd["critic_opt"])
        with torch.no_grad():
            self.log_ent_coef.copy_(sd["log_ent_coef"])
        if self.ent_coef_opt is not None:
            self.ent_coef_opt.load_state_dict(sd["ent_coef_opt"])
        self._adam = None  # load_state_dict replaced the optimisers' state tensors
        self.generator.set_state(sd["generator"].cpu())
