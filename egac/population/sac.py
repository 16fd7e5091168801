"""K SAC members whose updates run as one batched computation.

The members are stacked as egac/population/stacked.py describes (each built as its solo
:class:`egac.algos.sac.SAC`, its tensors — log α and log α's Adam state among them — moved
into stacks its own tensors view), so acting is each member's own ``act`` and a member's
checkpoint is its solo ``state_dict()``.

The update of all members is :meth:`egac.algos.sac.SAC._update` in the same order — α step,
critic step, actor step, Polyak step — over the stacked tensors: the soft TD target by the
solo :func:`~egac.algos.sac.compute_q_target` (it broadcasts over the member axis); the
twin critics' gradients of the solo :func:`~egac.algos.sac.compute_loss_q`, written out in
bf16 (egac/population/backprop.py, in the weights' own layout; egac/population/stacked.py
says why not in fp32 and to what they equal autograd's), autograd's in fp32; the solo α
and actor losses (:func:`~egac.algos.sac.compute_loss_ent_coef`,
:func:`~egac.algos.sac.compute_loss_pi`) vmapped over the members and differentiated by
autograd with respect to the policy's sample and its log-density, carried back to the
policy's weights by the policy's vector-Jacobian product: autograd's in fp32, written out in
bf16 (:func:`egac.population.backprop.gaussian_policy`). What stays per member in
Python: the two reparameterisation draws of each update, ε for π(s) then ε' for
a' ~ π(s'), from the member's generator in the solo order. Per-member scalars are
``(K,)`` tensors (``lr_actor``, ``lr_critic``, ``lr_ent_coef``, ``gamma``, ``tau``,
``target_entropy``), and each member tunes its own α.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torch.func import grad_and_value, vjp, vmap

from egac.algos.functional import Step
from egac.algos.sac import (
    SAC,
    compute_loss_ent_coef,
    compute_loss_pi,
    compute_loss_q,
    compute_q_target,
)
from egac.buffer import Batch
from egac.checks import ConfigError
from egac.config import Config
from egac.population import backprop
from egac.population.learner import PopulationLearner
from egac.population.stacked import StackedMembers, scored
from egac.population.td3 import PopulationTD3


def make_population_learner(cfgs: Sequence[Config], obs_dim: int, act_dim: int,
                            action_bound: float, device: torch.device, impl: str = "bmm"
                            ) -> PopulationLearner | StackedMembers:
    """The population learner of ``cfgs[0].algo.name``: :class:`PopulationSAC` for SAC,
    :class:`~egac.population.td3.PopulationTD3` for TD3,
    :class:`~egac.population.learner.PopulationLearner` for DDPG and Eg-ac."""
    cls = {"sac": PopulationSAC, "td3": PopulationTD3}.get(cfgs[0].algo.name,
                                                          PopulationLearner)
    return cls(cfgs, obs_dim, act_dim, action_bound, device, impl)


class PopulationSAC(StackedMembers):
    """K SAC members, stacked (module doc); the protocol of
    :class:`~egac.population.learner.PopulationLearner`, args as
    :class:`~egac.population.stacked.StackedMembers`'. The members must share the
    ``ent_coef`` mode (all tuned, or all fixed).

    ``update(batch, global_step, active)`` with a stacked :class:`~egac.buffer.Batch`
    (``(K, B, ...)``) returns the solo SAC's metrics, detached ``(K,)`` each, 0 for the
    inactive members: ``ent_coef_loss`` (α tuned), ``critic_loss``, ``actor_loss``,
    ``ent_coef``. Log α is parameter group ``ent_coef`` (``params["ent_coef"][0]``,
    ``(K,)``), with Adam state when α is tuned; SAC has no target actor.
    """

    ALGO = "sac"
    CRITIC_LOSS_SCALE = 0.5  # compute_loss_q: ½ (MSE₁ + MSE₂)
    WRITTEN_OUT_IN_FP32 = False  # its fp32 runs keep autograd's bits (stacked.py)

    def __init__(self, cfgs: Sequence[Config], obs_dim: int, act_dim: int,
                 action_bound: float, device: torch.device, impl: str = "bmm") -> None:
        super().__init__(cfgs, obs_dim, act_dim, action_bound, device, impl)
        self.bases: list[SAC]
        first = self.bases[0]
        self.auto_ent_coef = first.auto_ent_coef
        if any(m.auto_ent_coef != self.auto_ent_coef for m in self.bases):
            raise ConfigError("algo.ent_coef: members of a population must all tune α "
                              "('auto') or all fix it")
        self.add_group("ent_coef", [[m.log_ent_coef] for m in self.bases],
                       [m.ent_coef_opt for m in self.bases] if self.auto_ent_coef else None,
                       [c.algo.lr_ent_coef for c in cfgs])
        self.target_entropy = torch.tensor([m.target_entropy for m in self.bases],
                                           dtype=torch.float32, device=device)
        self._log_scale = first._log_scale  # act_dim and the bound are shared
        self._actor_spec = backprop.GaussianActorSpec.of(first.networks["actor"],
                                                         self.param_names["actor"])
        self._step = Step(self._update, "population SAC update", cfgs[0].algo.compile)

    def _draws(self, batch: Batch, active: Sequence[bool]) -> tuple[Tensor, Tensor]:
        """Each active member's ε (for π(s)) and ε' (for a' ~ π(s')), ``(K, B, act_dim)``
        each, from its generator in :meth:`egac.algos.sac.SAC.update_args`' order; zeros
        for the inactive members, which draw nothing."""
        shape = batch.action.shape[1:]
        zero = torch.zeros(shape, device=self.device)
        eps_pi, eps_next = [], []
        for m, a in zip(self.bases, active, strict=True):
            if a:
                eps_pi.append(torch.randn(shape, generator=m.generator, device=self.device))
                eps_next.append(torch.randn(shape, generator=m.generator, device=self.device))
            else:
                eps_pi.append(zero)
                eps_next.append(zero)
        return torch.stack(eps_pi), torch.stack(eps_next)

    def _update(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor,
                terminated: Tensor, eps_pi: Tensor, eps_next: Tensor,
                mask: Tensor | None, *tin: Tensor) -> dict[str, Tensor]:
        """One α, critic, actor and Polyak step of the members in ``mask`` (None: all), a
        pure function of tensors (compiled with ``algo.compile``), as
        :meth:`egac.algos.sac.SAC._update`: π(s) once, before the critic step, its
        vector-Jacobian product carrying the actor loss's gradient back after it; ``tin``:
        the arc guide's blend inputs (:meth:`guide_inputs`), the actor loss then scoring
        the blend of the policy's sample where the guide is on (log π stays the
        sample's, as solo). ``(K,)`` metrics, the inactive members' not yet zeroed."""
        batch = Batch(obs, action, reward, next_obs, terminated)
        aparams = [p.detach() for p in self.params["actor"]]
        if self.written_out:  # bf16: the policy's gradients written out too
            (action_pi, log_prob_raw), policy_vjp = backprop.gaussian_policy(
                self._actor_spec, aparams, obs, eps_pi, self.compute_dtype)
        else:
            (action_pi, log_prob_raw), policy_vjp = vjp(
                lambda ap: self.network("actor", ap)(obs, eps=eps_pi), aparams)
        log_prob_pi = log_prob_raw + self._log_scale

        metrics: dict[str, Tensor] = {}
        log_alpha = self.params["ent_coef"][0]
        ent_coef = log_alpha.detach().exp()  # (K,): α before its step, as solo
        if self.auto_ent_coef:
            g_ent, loss_ent = vmap(grad_and_value(compute_loss_ent_coef))(
                log_alpha.detach(), log_prob_pi.detach(), self.target_entropy)
            self.adam("ent_coef", [g_ent], mask)
            metrics["ent_coef_loss"] = loss_ent.detach()

        with torch.no_grad():
            def next_policy(o: Tensor, generator: None, eps: Tensor) -> tuple[Tensor, Tensor]:
                return self.network("actor", aparams)(o, eps=eps)
            q_target = compute_q_target(next_policy, self.target("critic"), batch,
                                        self.gamma.unsqueeze(-1), ent_coef.unsqueeze(-1),
                                        self._log_scale, None, eps_next)

        loss_q = self.critic_step(compute_loss_q, batch, q_target, mask)
        critic = self.network("critic")  # as it is after its step

        def actor_total(a: Tensor, lp: Tensor) -> tuple[Tensor, Tensor]:
            q1, q2 = critic(obs, self.blended(obs, a, tin))
            losses = vmap(lambda q1, q2, lp, alpha: compute_loss_pi(
                scored(q1, q2), obs, a, lp, alpha))(q1, q2, lp + self._log_scale, ent_coef)
            return losses.sum(), losses.detach()

        (g_action, g_log_prob), (_, loss_pi) = grad_and_value(
            actor_total, argnums=(0, 1), has_aux=True)(action_pi.detach(), log_prob_raw.detach())
        (grads_pi,) = policy_vjp((g_action, g_log_prob))
        self.adam("actor", grads_pi, mask)
        self.soft_update(("critic",), mask)
        metrics.update(critic_loss=loss_q, actor_loss=loss_pi, ent_coef=ent_coef)
        return metrics

    def update(self, batch: Batch, global_step: int,
               active: Sequence[bool] | None = None) -> dict[str, Tensor]:
        """One SAC update of the ``active`` members (all when ``None``); detached ``(K,)``
        metrics, 0 for the inactive members (so that summing them stays finite)."""
        active = [True] * self.k if active is None else list(active)
        mask = self.mask(active)
        eps_pi, eps_next = self._draws(batch, active)  # then the guide's, as solo
        tin = self.guide_inputs(batch, global_step, active)
        metrics = self._step(batch.obs, batch.action, batch.reward, batch.next_obs,
                             batch.terminated, eps_pi, eps_next, mask, *tin)
        for k, a in enumerate(active):
            self.n_updates[k] += a
        if mask is not None:
            metrics = {n: torch.where(mask, v, torch.zeros_like(v)) for n, v in metrics.items()}
        return metrics
