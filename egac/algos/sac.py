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
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from egac.algos.base import OffPolicyConfig, OffPolicyLearner
from egac.algos.functional import (
    Adam,
    adam_step,
    detached,
    functional_call,
    grads_and_value,
    vjp_of,
)
from egac.algos.td3 import ActionTransform
from egac.buffer import Batch
from egac.checks import check
from egac.nets import SquashedGaussianActor, TwinCritic


@dataclass
class SACConfig(OffPolicyConfig):
    """SAC hyper-parameters (Hydra group ``algo``); the shared ones as for DDPG."""

    lr_ent_coef: float = 1e-3
    """Adam learning rate of log α (when ``ent_coef`` is auto)."""
    ent_coef: str | float = "auto"
    """Entropy coefficient α: ``auto`` (tuned on log α) or a fixed positive number."""
    ent_coef_init: float = 0.1
    """Initial α when tuned. SB3's 1.0 suits rewards of order 1; Eq. 35's are a few tenths
    of a metre per step against an entropy of up to 3·log 2 ≈ 2 nats, so α = 1 buys
    entropy at ten times the reward for the first thousands of updates and a 3000-step run
    learns nothing (README "Learning on the ARA task")."""
    target_entropy: str | float = "auto"
    """Entropy target of the α tuning, in the normalised action space; ``auto`` = −act_dim."""
    q_bound: float | None = None
    """Critic output bound; null (default) for unbounded: soft Q values include −α·log π."""

    def validate(self, prefix: str = "algo") -> None:
        """Raise ``ConfigError("<prefix>.<key>: ...")`` for the first bad value."""
        super().validate(prefix)
        check(self.lr_ent_coef > 0, f"{prefix}.lr_ent_coef",
              f"must be > 0, got {self.lr_ent_coef}")
        check(self.lr_ent_coef <= 1, f"{prefix}.lr_ent_coef",
              f"must be <= 1 (an Adam step size), got {self.lr_ent_coef}")
        check(self.ent_coef == "auto" or (_is_number(self.ent_coef) and self.ent_coef > 0),
              f"{prefix}.ent_coef", f"must be 'auto' or a number > 0, got {self.ent_coef!r}")
        check(self.ent_coef_init > 0, f"{prefix}.ent_coef_init",
              f"must be > 0, got {self.ent_coef_init}")
        check(self.target_entropy == "auto" or _is_number(self.target_entropy),
              f"{prefix}.target_entropy",
              f"must be 'auto' or a number, got {self.target_entropy!r}")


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


class SAC(OffPolicyLearner):
    """SAC learner: squashed Gaussian policy π, twin critics Q₁, Q₂ and their targets.

    Args: as :class:`~egac.algos.base.OffPolicyLearner`; ``seed`` also seeds the draws of
    the policy's samples, both when acting and in updates (reparameterisation noise).

        action_transform: maps the policy's sample a inside the actor loss, which then
            scores min_k Q_k(s, transform(s, a)) (a guide's blend, egac/algos/guided.py);
            the entropy term keeps log π(a|s) of the sample itself. Identity when ``None``
            or when its ``inputs`` are ``None``; a public attribute, as TD3's.

    Modes (see :mod:`egac.nets`): π acts through its eval ``act`` chain; the target critics
    stay in eval mode; π and the critics are in train mode during :meth:`update` (π also
    draws the target's a' there, since SAC has no target policy). With the default
    dropout 0 the modes give the same outputs.
    """

    NAME = "SAC"
    TARGETS = ("critic",)

    def __init__(self, obs_dim: int, act_dim: int, action_bound: float,
                 cfg: SACConfig | None = None, device: torch.device | str = "cpu",
                 seed: int = 0, action_transform: ActionTransform | None = None) -> None:
        cfg = cfg if cfg is not None else SACConfig()
        cfg.validate()  # before α is read from it (the base validates again, cheaply)
        self.auto_ent_coef = cfg.ent_coef == "auto"
        init = cfg.ent_coef_init if self.auto_ent_coef else float(cfg.ent_coef)
        self.log_ent_coef = torch.tensor(math.log(init), device=torch.device(device),
                                         requires_grad=self.auto_ent_coef)
        super().__init__(obs_dim, act_dim, action_bound, cfg, device, seed)
        self.target_entropy = (-float(act_dim) if cfg.target_entropy == "auto"
                               else float(cfg.target_entropy))
        # log π of the scaled action + d·log b = log π in the normalised space (module doc).
        self._log_scale = act_dim * math.log(self.action_bound)
        self.action_transform = action_transform

    def build_networks(self) -> dict[str, nn.Module]:
        cfg = self.cfg
        actor = SquashedGaussianActor(self.obs_dim, self.act_dim, cfg.actor_hidden,
                                      cfg.dropout, self.action_bound, obs_scale=cfg.obs_scale)
        critic = TwinCritic(self.obs_dim, self.act_dim, cfg.critic_state_hidden,
                            cfg.critic_action_hidden, cfg.critic_joint_hidden, cfg.dropout,
                            cfg.q_bound, action_scale=self.action_bound,
                            obs_scale=cfg.obs_scale)
        return {"actor": actor, "critic": critic}

    def build_optimisers(self) -> dict[str, Adam | None]:
        """The base's two, and ``ent_coef_opt`` on log α when α is tuned (else None)."""
        opts = super().build_optimisers()
        opts["ent_coef_opt"] = (Adam([self.log_ent_coef], lr=self.cfg.lr_ent_coef)
                                if self.auto_ent_coef else None)
        return opts

    # ----------------------------------------------------------------------------- acting
    @torch.no_grad()
    def policy_action(self, obs: Tensor, explore: bool = True) -> Tensor:
        """A sample of π(s) (explore) or b·tanh(mean) (not)."""
        return self.actor.act(obs, deterministic=not explore, generator=self.generator)

    # ---------------------------------------------------------------------------- learning
    def update_args(self, batch: Batch, global_step: int) -> tuple[Any, ...]:
        # The policy's two normal draws, in a fixed order: π(s) for the actor and α
        # losses, then a' ~ π(s') for the target.
        shape = batch.action.shape
        eps_pi = torch.randn(shape, generator=self.generator, device=self.device)
        eps_next = torch.randn(shape, generator=self.generator, device=self.device)
        tin = None
        if self.action_transform is not None:
            tin = self.action_transform.inputs(batch, global_step)
        return (batch.obs, batch.action, batch.reward, batch.next_obs, batch.terminated,
                eps_pi, eps_next, *(tin or ()))

    def _update(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor,
                terminated: Tensor, eps_pi: Tensor, eps_next: Tensor,
                *tin: Tensor) -> dict[str, Tensor]:
        """One α, critic, actor and Polyak step, a pure function of tensors
        (egac/algos/functional.py), in Stable-Baselines3's order.

        π(s) is evaluated once, before the critic step: its vector-Jacobian product
        carries the actor loss's gradient back after the critic step. Every network call
        goes through :meth:`mixed` (``algo.precision``). ``tin``: the action transform's
        inputs, when it is on.
        """
        actor_state = self.actor_opt.tensors()
        batch = Batch(obs, action, reward, next_obs, terminated)
        a_names = self.param_names["actor"]
        aparams = detached(a_names, actor_state[0])

        def policy(ap: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
            return self.mixed(functional_call)(self.actor, ap, (obs,), {"eps": eps_pi})

        (action_pi, log_prob_raw), policy_vjp = vjp_of(policy, aparams)
        log_prob_pi = log_prob_raw + self._log_scale

        metrics: dict[str, Tensor] = {}
        ent_coef = self.log_ent_coef.detach().exp()
        if self.ent_coef_opt is not None:
            ent_state = self.ent_coef_opt.tensors()
            g_ent, loss_ent = grads_and_value(
                compute_loss_ent_coef, ent_state[0][0].detach(), log_prob_pi.detach(),
                self.target_entropy)
            adam_step(self.ent_coef_opt, ent_state, [g_ent])
            metrics["ent_coef_loss"] = loss_ent.detach()

        with torch.no_grad():
            q_target = compute_q_target(
                self.mixed(lambda o, generator, eps: functional_call(self.actor, aparams, (o,),
                                                                     {"eps": eps})),
                self.mixed(self.critic_target), batch, self._gamma, ent_coef,
                self._log_scale, None, eps_next)

        value_q = self.gradient_step("critic", lambda q: compute_loss_q(q, batch, q_target))
        critic = self.as_function("critic")  # as it is after its step

        transform = self.action_transform if tin else None

        def loss_pi(a: Tensor, lp: Tensor) -> Tensor:
            if transform is not None:
                a = transform(obs, a, *tin)  # the guide's blend; log π stays the sample's
            return compute_loss_pi(critic, obs, a, lp + self._log_scale, ent_coef)

        (g_action, g_log_prob), value_pi = grads_and_value(
            loss_pi, action_pi.detach(), log_prob_raw.detach(), argnums=(0, 1))
        (grads_pi,) = policy_vjp((g_action, g_log_prob))
        adam_step(self.actor_opt, actor_state, [grads_pi[n] for n in a_names])

        self.soft_update_targets()
        metrics.update(critic_loss=value_q, actor_loss=value_pi.detach(),
                       ent_coef=ent_coef)
        return metrics

    # -------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """The base's state and log α."""
        return super().state_dict() | {"log_ent_coef": self.log_ent_coef.detach().clone()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        super().load_state_dict(sd)
        with torch.no_grad():
            self.log_ent_coef.copy_(sd["log_ent_coef"])
