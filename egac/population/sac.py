"""K SAC members whose updates run as one batched computation.

As :class:`egac.population.learner.PopulationLearner` does for DDPG and Eg-ac: each member
is built exactly as the solo :class:`egac.algos.sac.SAC` builds it (``seeded_init(seed)``,
its generator), then its parameters, target critics, Adam moments and step counts, and its
temperature log α with its own Adam state, are *moved into* tensors stacked along a
leading member axis, the member's own tensors becoming views of row k. So acting is each
member's own ``act`` (its warm-up draws and policy samples from its own generator), and a
member's checkpoint state is its own ``state_dict()``, the solo format that ``resume=``
and :func:`egac.evaluate.load_policy` load.

The update of all members is :meth:`egac.algos.sac.SAC._update` in the same order — α step,
critic step, actor step, Polyak step — over the stacked tensors: the networks' own forward
with every ``nn.Linear`` a batched product (:func:`~egac.population.learner.stacked_module`),
the soft TD target by the solo :func:`~egac.algos.sac.compute_q_target` (it broadcasts
over the member axis), and the solo losses (:func:`~egac.algos.sac.compute_loss_q`,
:func:`~egac.algos.sac.compute_loss_pi`, :func:`~egac.algos.sac.compute_loss_ent_coef`)
vmapped over the members' network outputs, their sum differentiated (the members'
gradients are independent). What stays per member in Python: the two reparameterisation
draws of each update, ε for π(s) then ε' for a' ~ π(s'), from the member's generator in
the solo order. Per-member scalars are ``(K,)`` tensors (``lr_actor``, ``lr_critic``,
``lr_ent_coef``, ``gamma``, ``tau``, ``target_entropy``), and each member tunes its own α.

Activity masks as in learner.py: an inactive member draws nothing and its parameters,
targets, log α, Adam moments and step counts are left exactly as they were.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor
from torch.func import functional_call, grad_and_value, vjp, vmap
from torch.utils._pytree import tree_map

from egac.algos.functional import Step, in_precision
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
from egac.population.learner import PopulationLearner, stacked_module

log = logging.getLogger(__name__)

NETS = ("actor", "critic", "ent_coef")
"""The stacked parameter groups, each with its own Adam state; ``ent_coef`` is log α."""


def make_population_learner(cfgs: Sequence[Config], obs_dim: int, act_dim: int,
                            action_bound: float, device: torch.device, impl: str = "bmm"
                            ) -> PopulationLearner | PopulationSAC:
    """The population learner of ``cfgs[0].algo.name``: :class:`PopulationSAC` for SAC,
    :class:`~egac.population.learner.PopulationLearner` for DDPG and Eg-ac."""
    cls = PopulationSAC if cfgs[0].algo.name == "sac" else PopulationLearner
    return cls(cfgs, obs_dim, act_dim, action_bound, device, impl)


def _stack(per_member: list[list[Tensor]]) -> list[Tensor]:
    """Stack member tensors ``i`` into ``(K, ...)`` and make each member's tensor a view of
    its row, so the member objects see every update in place (learner.py's ``_stack``)."""
    stacked = []
    for i in range(len(per_member[0])):
        s = torch.stack([m[i].detach() for m in per_member]).contiguous()
        for k, m in enumerate(per_member):
            m[i].data = s[k]
        stacked.append(s)
    return stacked


def _keep(mask: Tensor | None, new: Tensor, old: Tensor) -> Tensor:
    """``new`` for active members, ``old`` for the others (mask ``(K,)``; None: all)."""
    if mask is None:
        return new
    return torch.where(mask.view((-1,) + (1,) * (new.dim() - 1)), new, old)


def _scored(q1: Tensor, q2: Tensor) -> Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]:
    """A twin critic that answers ``(q1, q2)`` whatever it is asked: inside the vmap over
    members, the solo losses score the values the stacked critic computed for the member."""
    return lambda obs, action: (q1, q2)


class PopulationSAC:
    """K SAC members, stacked (module doc); the protocol of
    :class:`~egac.population.learner.PopulationLearner`.

    Args:
        cfgs: the members' validated configs (``algo.name`` sac, same network shapes and
            ``ent_coef`` mode; :func:`egac.population.trainer.check_population` checks
            the rest).
        obs_dim, act_dim, action_bound: as the solo learner's.
        device: where everything lives.
        impl: ``"bmm"``; ``"vmap"`` is answered with ``"bmm"`` and a warning.

    ``act(obs (K, n, obs_dim), global_step, acting) -> (K, n, act_dim)``;
    ``update(batch, global_step, active)`` with a stacked :class:`~egac.buffer.Batch`
    (``(K, B, ...)``) returns the solo SAC's metrics, detached ``(K,)`` each, 0 for the
    inactive members: ``ent_coef_loss`` (α tuned), ``critic_loss``, ``actor_loss``,
    ``ent_coef``.

    ``params``, ``exp_avg``, ``exp_avg_sq`` and ``steps`` hold the stacked tensors by group
    (:data:`NETS`); ``targets`` the target critic's (SAC has no target actor: ``actor`` is
    empty).
    """

    def __init__(self, cfgs: Sequence[Config], obs_dim: int, act_dim: int,
                 action_bound: float, device: torch.device, impl: str = "bmm") -> None:
        for c in cfgs:
            if c.algo.name != "sac":
                raise ConfigError(f"algo.name: a SAC population trains sac, got {c.algo.name!r}")
            if c.algo.dropout != 0:
                raise ConfigError(
                    f"algo.dropout: must be 0 in a population, got {c.algo.dropout} (seed "
                    f"{c.seed}): dropout draws from the global torch RNG, one stream that the "
                    "members cannot split, so a member's masks would depend on its neighbours")
        if impl != "bmm":
            log.warning("impl=%s: SAC populations run the batched products (bmm) only", impl)
        self.k = k = len(cfgs)
        self.precision = cfgs[0].algo.precision
        self.device = device
        self.act_dim = act_dim
        self.members: list[SAC] = [SAC(obs_dim, act_dim, action_bound, c.algo, device, c.seed)
                                   for c in cfgs]
        first = self.members[0]
        self.auto_ent_coef = first.auto_ent_coef
        if any(m.auto_ent_coef != self.auto_ent_coef for m in self.members):
            raise ConfigError("algo.ent_coef: members of a population must all tune α "
                              "('auto') or all fix it")
        self.param_names = first.param_names
        self._log_scale = first._log_scale  # act_dim and the bound are shared
        opts: dict[str, list[Any]] = {
            "actor": [m.actor_opt for m in self.members],
            "critic": [m.critic_opt for m in self.members],
            "ent_coef": [m.ent_coef_opt for m in self.members] if self.auto_ent_coef else []}
        self.params: dict[str, list[Tensor]] = {
            "actor": _stack([list(m.actor.parameters()) for m in self.members]),
            "critic": _stack([list(m.critic.parameters()) for m in self.members]),
            "ent_coef": _stack([[m.log_ent_coef] for m in self.members])}
        self.targets: dict[str, list[Tensor]] = {
            "actor": [],
            "critic": _stack([list(m.critic_target.parameters()) for m in self.members])}
        self.exp_avg: dict[str, list[Tensor]] = {}
        self.exp_avg_sq: dict[str, list[Tensor]] = {}
        self.steps: dict[str, Tensor] = {}
        for net, net_opts in opts.items():
            if net_opts:
                self.exp_avg[net] = _stack([o.exp_avg for o in net_opts])
                self.exp_avg_sq[net] = _stack([o.exp_avg_sq for o in net_opts])
                self.steps[net] = _stack([[o.step] for o in net_opts])[0]
        self.betas = (first.actor_opt.beta1, first.actor_opt.beta2)
        self.eps = first.actor_opt.eps
        f64 = dict(dtype=torch.float64, device=device)
        self.lr = {"actor": torch.tensor([c.algo.lr_actor for c in cfgs], **f64),
                   "critic": torch.tensor([c.algo.lr_critic for c in cfgs], **f64),
                   "ent_coef": torch.tensor([c.algo.lr_ent_coef for c in cfgs], **f64)}
        f32 = dict(dtype=torch.float32, device=device)
        self.gamma = torch.tensor([c.algo.gamma for c in cfgs], **f32)
        self.tau = torch.tensor([c.algo.tau for c in cfgs], **f32)
        self.target_entropy = torch.tensor([m.target_entropy for m in self.members], **f32)
        self.stacked = {"actor": stacked_module(first.actor, k),
                        "critic": stacked_module(first.critic, k)}
        self.stacked_target = stacked_module(first.critic_target, k)
        self._step = Step(self._update, "population SAC update", cfgs[0].algo.compile)
        self.n_updates = [0] * k
        """Each member's update count."""
        self._masks: dict[tuple[bool, ...], Tensor] = {}

    # ------------------------------------------------------------------------ acting
    def act(self, obs: Tensor, global_step: int,
            acting: Sequence[bool] | None = None) -> Tensor:
        """Each member's own action on its envs: ``(K, n, obs_dim) -> (K, n, act_dim)``;
        zeros for members not ``acting`` (frozen ones)."""
        return torch.stack([m.act(obs[k], global_step) if acting is None or acting[k]
                            else obs.new_zeros(obs.shape[1], self.act_dim)
                            for k, m in enumerate(self.members)])

    # ---------------------------------------------------------------------- learning
    def _fn(self, module: torch.nn.Module, names: list[str], params: list[Tensor]
            ) -> Callable[..., Any]:
        """Stacked ``module`` as a function of stacked ``params``, in ``algo.precision``
        (bf16: products under autocast, float32 outputs, as the solo ``mixed``)."""
        p = dict(zip(names, params, strict=True))
        return in_precision(lambda *args, **kwargs: functional_call(module, p, args, kwargs),
                            self.precision, self.device)

    def _draws(self, batch: Batch, active: Sequence[bool]) -> tuple[Tensor, Tensor]:
        """Each active member's ε (for π(s)) and ε' (for a' ~ π(s')), ``(K, B, act_dim)``
        each, from its generator in :meth:`egac.algos.sac.SAC.update_args`' order; zeros
        for the inactive members, which draw nothing."""
        shape = batch.action.shape[1:]
        zero = torch.zeros(shape, device=self.device)
        eps_pi, eps_next = [], []
        for m, a in zip(self.members, active, strict=True):
            if a:
                eps_pi.append(torch.randn(shape, generator=m.generator, device=self.device))
                eps_next.append(torch.randn(shape, generator=m.generator, device=self.device))
            else:
                eps_pi.append(zero)
                eps_next.append(zero)
        return torch.stack(eps_pi), torch.stack(eps_next)

    @torch.no_grad()
    def _adam(self, net: str, grads: list[Tensor], mask: Tensor | None) -> None:
        """:func:`egac.algos.functional.adam_step` for the active members at once, each
        with its learning rate (``(K,)``; the bias corrections in float64, as there). An
        inactive member's step count stays, so its next step is its own."""
        b1, b2 = self.betas
        step = self.steps[net]
        step.add_(1 if mask is None else mask.to(step.dtype))
        t64 = step.to(torch.float64)
        step_size = (self.lr[net] / (1.0 - b1 ** t64)).to(torch.float32)
        bc2_sqrt = (1.0 - b2 ** t64).sqrt().to(torch.float32)
        for i, p in enumerate(self.params[net]):
            g, m, v = grads[i], self.exp_avg[net][i], self.exp_avg_sq[net][i]
            shape = (-1,) + (1,) * (p.dim() - 1)
            m_new = m.lerp(g, 1.0 - b1)
            v_new = (v * b2).addcmul_(g, g, value=1.0 - b2)
            p_new = p - step_size.view(shape) * (m_new / (v_new.sqrt()
                                                          / bc2_sqrt.view(shape)).add_(self.eps))
            m.copy_(_keep(mask, m_new, m))
            v.copy_(_keep(mask, v_new, v))
            p.copy_(_keep(mask, p_new, p))

    def _update(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor,
                terminated: Tensor, eps_pi: Tensor, eps_next: Tensor,
                mask: Tensor | None) -> dict[str, Tensor]:
        """One α, critic, actor and Polyak step of every active member, a pure function of
        tensors (compiled with ``algo.compile``), as :meth:`egac.algos.sac.SAC._update`:
        π(s) once, before the critic step, its vector-Jacobian product carrying the actor
        loss's gradient back after it. ``(K,)`` metrics, not yet masked."""
        batch = Batch(obs, action, reward, next_obs, terminated)
        a_names, c_names = self.param_names["actor"], self.param_names["critic"]
        aparams = [p.detach() for p in self.params["actor"]]

        def policy(ap: list[Tensor]) -> tuple[Tensor, Tensor]:
            return self._fn(self.stacked["actor"], a_names, ap)(obs, eps=eps_pi)

        (action_pi, log_prob_raw), policy_vjp = vjp(policy, aparams)
        log_prob_pi = log_prob_raw + self._log_scale

        metrics: dict[str, Tensor] = {}
        log_alpha = self.params["ent_coef"][0]
        ent_coef = log_alpha.detach().exp()  # (K,): α before its step, as solo
        if self.auto_ent_coef:
            g_ent, loss_ent = vmap(grad_and_value(compute_loss_ent_coef))(
                log_alpha.detach(), log_prob_pi.detach(), self.target_entropy)
            self._adam("ent_coef", [g_ent], mask)
            metrics["ent_coef_loss"] = loss_ent.detach()

        with torch.no_grad():
            def next_policy(o: Tensor, generator: None, eps: Tensor) -> tuple[Tensor, Tensor]:
                return self._fn(self.stacked["actor"], a_names, aparams)(o, eps=eps)
            q_target = compute_q_target(
                next_policy, self._fn(self.stacked_target, c_names, self.targets["critic"]),
                batch, self.gamma.unsqueeze(-1), ent_coef.unsqueeze(-1), self._log_scale,
                None, eps_next)

        def critic_total(pc: list[Tensor]) -> tuple[Tensor, Tensor]:
            q1, q2 = self._fn(self.stacked["critic"], c_names, pc)(obs, action)
            losses = vmap(lambda q1, q2, y: compute_loss_q(_scored(q1, q2), batch, y))(
                q1, q2, q_target)
            return losses.sum(), losses.detach()

        grads, (_, loss_q) = grad_and_value(critic_total, has_aux=True)(
            [p.detach() for p in self.params["critic"]])
        self._adam("critic", grads, mask)
        critic = self._fn(self.stacked["critic"], c_names,
                          [p.detach() for p in self.params["critic"]])  # after its step

        def actor_total(a: Tensor, lp: Tensor) -> tuple[Tensor, Tensor]:
            q1, q2 = critic(obs, a)
            losses = vmap(lambda q1, q2, lp, alpha: compute_loss_pi(
                _scored(q1, q2), obs, a, lp, alpha))(q1, q2, lp + self._log_scale, ent_coef)
            return losses.sum(), losses.detach()

        (g_action, g_log_prob), (_, loss_pi) = grad_and_value(
            actor_total, argnums=(0, 1), has_aux=True)(action_pi.detach(), log_prob_raw.detach())
        (grads_pi,) = policy_vjp((g_action, g_log_prob))
        self._adam("actor", grads_pi, mask)

        with torch.no_grad():  # Polyak step of the target critics, each member with its τ
            for t, p in zip(self.targets["critic"], self.params["critic"], strict=True):
                t.copy_(_keep(mask, t.lerp(p, self.tau.view((-1,) + (1,) * (p.dim() - 1))), t))
        metrics.update(critic_loss=loss_q, actor_loss=loss_pi, ent_coef=ent_coef)
        return metrics

    def _mask(self, active: Sequence[bool]) -> Tensor | None:
        """``active`` as a ``(K,)`` bool tensor on the device, or ``None`` when all are
        (cached: the set changes a few times a run)."""
        key = tuple(bool(a) for a in active)
        if all(key):
            return None
        if key not in self._masks:
            self._masks[key] = torch.tensor(key, device=self.device)
        return self._masks[key]

    def update(self, batch: Batch, global_step: int,
               active: Sequence[bool] | None = None) -> dict[str, Tensor]:
        """One SAC update of the ``active`` members (all when ``None``); detached ``(K,)``
        metrics, 0 for the inactive members (so that summing them stays finite)."""
        active = [True] * self.k if active is None else list(active)
        mask = self._mask(active)
        eps_pi, eps_next = self._draws(batch, active)
        metrics = self._step(batch.obs, batch.action, batch.reward, batch.next_obs,
                             batch.terminated, eps_pi, eps_next, mask)
        for k, a in enumerate(active):
            self.n_updates[k] += a
        if mask is not None:
            metrics = {n: torch.where(mask, v, torch.zeros_like(v)) for n, v in metrics.items()}
        return metrics

    # ------------------------------------------------------------------- the members
    def member_state_dict(self, k: int) -> dict[str, Any]:
        """Member ``k``'s state as its solo SAC's ``state_dict()`` holds it (tensors copied
        out of the stacks, so a checkpoint holds only the member's rows)."""
        return tree_map(lambda x: x.clone() if isinstance(x, Tensor) else x,
                        self.members[k].state_dict())

    def load_member_state_dict(self, k: int, sd: dict[str, Any]) -> None:
        """Restore member ``k`` from its solo SAC's state dict: its own ``load_state_dict``
        copies into its rows of the stacks in place; its update count is its critic's Adam
        step count (one step per update)."""
        self.members[k].load_state_dict(sd)
        self.n_updates[k] = int(self.members[k].critic_opt.step.item())

    def act_metrics(self, k: int) -> dict[str, Tensor]:
        """Member ``k``'s acting metrics (SAC has none)."""
        return self.members[k].act_metrics()
