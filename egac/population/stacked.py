"""What the SAC and TD3 populations (sac.py, td3.py) share: K solo learners whose tensors
are moved into stacks along a leading member axis.

Each member is built exactly as its solo learner builds it (``seeded_init(seed)``, its
generator; with its guide, :class:`~egac.algos.guided.Guided`, where ``algo.guide`` sets
one: ``members`` are those learners, ``bases`` their SAC or TD3); then its parameters,
target copies, Adam moments and step counts are *moved into* tensors stacked along a
leading member axis, the member's own tensors becoming views of row k (learner.py's
approach). The member objects stay whole and current, so acting is each member's own
``act`` (its warm-up draws and exploration from its own generator), and a member's
checkpoint state is its own ``state_dict()``, the solo format that ``resume=``
and :func:`egac.evaluate.load_policy` load.

The batched update runs the networks' own forward with every ``nn.Linear`` a batched
product (:func:`~egac.population.learner.stacked_module`). TD3's gradients are written out
(:func:`egac.population.backprop.twin_critic_grads`,
:func:`egac.population.backprop.actor_grads`), and so are SAC's critic and policy gradients
in bf16 (:func:`~egac.population.backprop.gaussian_policy`): in the weights' own layout,
which Adam reads at the speed of its arithmetic, where autograd's are transposed views. In
fp32 they are autograd's bits on the same stacked forward (on the Xeon this was built on; to
the last bits elsewhere, tests/test_population_backprop.py); in bf16 the critic's are
autograd's under autocast, the actors' to bf16 rounding (from their heads' float32 outputs
on they compute in float32, where autocast stays in bfloat16; DDPG's does the same).
Elsewhere the gradients are autograd's: the solo losses vmapped over the members' network
outputs (:func:`scored`), their sum differentiated (the members' gradients are
independent). Compiled, Inductor fuses the written-out graphs differently from autograd's,
so a compiled run parts from the autograd version's in the last bits within its first
episodes; SAC in fp32 keeps autograd's, so that its compiled runs stay those recorded
before (written out it measured ~11% faster per update; benchmarks/RESULTS.md, "SAC and TD3
bf16 populations with written-out gradients").

Adam and the Polyak step are masked: an inactive member — one warming
up to its own ``learning_starts``, or frozen after a failure — draws nothing, and its
parameters, targets, Adam moments and step counts are left exactly as they were
(``torch.where`` over the ``(K,)`` mask, so that a NaN member's gradients cannot leak in).
With the arc guide (Eg-SAC, Eg-TD3), the actor loss scores the blend μ(s) ⊕ E(s) of each
member whose guide is on (:meth:`StackedMembers.blended`), its a^E and η drawn as its solo
update draws them (:func:`~egac.population.learner.guide_inputs`); the other guides leave
the update as it is (their work is in acting, storing and when updates start).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import torch
from torch import Tensor, nn
from torch.func import functional_call, grad_and_value, vmap
from torch.utils._pytree import tree_map

from egac.algos.base import OffPolicyLearner
from egac.algos.functional import Adam, compute_dtype, in_precision
from egac.algos.guided import Guided
from egac.buffer import Batch
from egac.checks import ConfigError
from egac.config import Config, make_learner
from egac.nets import TwinCritic
from egac.population import backprop
from egac.population.learner import (
    MaskCache,
    act_one_by_one,
    guide_inputs,
    masked_adam_,
    masked_soft_update_,
    stack,
    stacked_module,
)

log = logging.getLogger(__name__)


def scored(*q: Tensor) -> Callable[..., Any]:
    """A network that answers ``q`` (one tensor, or a twin critic's pair) whatever it is
    asked: inside a vmap over members, a solo loss scores the values the stacked network
    computed for the member."""
    out = q[0] if len(q) == 1 else q
    return lambda *inputs: out


class StackedMembers:
    """K solo learners of :attr:`ALGO`, stacked (module doc); the protocol of
    :class:`~egac.population.learner.PopulationLearner` but for ``update``, which the
    subclass defines.

    Args:
        cfgs: the members' validated configs (same ``algo.name`` and network shapes;
            :func:`egac.population.trainer.check_population` checks the rest).
        obs_dim, act_dim, action_bound: as the solo learners'.
        device: where everything lives.
        impl: ``"bmm"``; ``"vmap"`` is answered with ``"bmm"`` and a warning.

    ``params``, ``exp_avg``, ``exp_avg_sq`` and ``steps`` hold the stacked tensors by group
    (a network, or SAC's log α); ``targets`` those of the target networks (an ``actor``
    entry always, empty where there is no target actor); ``lr`` the ``(K,)`` learning rates
    (float64, as Adam's Python floats); ``gamma`` and ``tau`` the ``(K,)`` discount and
    Polyak rates; ``n_updates`` each member's update count.
    """

    ALGO: ClassVar[str]
    CRITIC_LOSS_SCALE: ClassVar[float | None] = None
    """Where set, the solo twin-critic loss is ``scale`` · (MSE₁ + MSE₂) and the critic
    step's gradients are written out for it
    (:func:`egac.population.backprop.twin_critic_grads`); None: autograd differentiates
    the solo loss (:meth:`critic_step`)."""
    WRITTEN_OUT_IN_FP32: ClassVar[bool] = True
    """Whether fp32 members write the critic's gradients out too (else only bf16 ones)."""

    def __init__(self, cfgs: Sequence[Config], obs_dim: int, act_dim: int,
                 action_bound: float, device: torch.device, impl: str = "bmm") -> None:
        for c in cfgs:
            if c.algo.name != self.ALGO:
                raise ConfigError(f"algo.name: a {self.ALGO} population trains {self.ALGO}, "
                                  f"got {c.algo.name!r}")
            if c.algo.dropout != 0:
                raise ConfigError(
                    f"algo.dropout: must be 0 in a population, got {c.algo.dropout} (seed "
                    f"{c.seed}): dropout draws from the global torch RNG, one stream that the "
                    "members cannot split, so a member's masks would depend on its neighbours")
        if impl != "bmm":
            log.warning("impl=%s: %s populations run the batched products (bmm) only",
                        impl, self.ALGO)
        self.k = k = len(cfgs)
        self.precision = cfgs[0].algo.precision
        self.device = device
        self.act_dim = act_dim
        self.members: list[Any] = [make_learner(c.algo, obs_dim, act_dim, action_bound,
                                                device, c.seed) for c in cfgs]
        """What the trainer sees of each member: its solo learner (a guided one,
        :class:`~egac.algos.guided.Guided`, where ``algo.guide`` is set), so acting, the
        guide's hooks and checkpoints are the solo run's."""
        self.bases: list[Any] = [m.base if isinstance(m, Guided) else m for m in self.members]
        """Each member's base learner (SAC or TD3), whose tensors are stacked."""
        first: OffPolicyLearner = self.bases[0]
        self.param_names = first.param_names
        self.params: dict[str, list[Tensor]] = {}
        self.exp_avg: dict[str, list[Tensor]] = {}
        self.exp_avg_sq: dict[str, list[Tensor]] = {}
        self.steps: dict[str, Tensor] = {}
        self.lr: dict[str, Tensor] = {}
        lrs = {"actor": [c.algo.lr_actor for c in cfgs], "critic": [c.algo.lr_critic for c in cfgs]}
        for net in first.networks:
            self.add_group(net, [list(m.networks[net].parameters()) for m in self.bases],
                           [getattr(m, f"{net}_opt") for m in self.bases], lrs[net])
        self.targets: dict[str, list[Tensor]] = {"actor": []}
        for net in first.targets:
            self.targets[net] = stack([list(m.targets[net].parameters()) for m in self.bases])
        self.betas = (first.actor_opt.beta1, first.actor_opt.beta2)
        self.eps = first.actor_opt.eps
        f32 = dict(dtype=torch.float32, device=device)
        self.gamma = torch.tensor([c.algo.gamma for c in cfgs], **f32)
        self.tau = torch.tensor([c.algo.tau for c in cfgs], **f32)
        self.stacked = {n: stacked_module(m, k) for n, m in first.networks.items()}
        self.stacked_targets = {n: stacked_module(m, k) for n, m in first.targets.items()}
        self.n_updates = [0] * k
        """Each member's update count."""
        self.blends = [getattr(m, "action_transform", None) for m in self.bases]
        """Each member's arc-guide blend inside its actor loss
        (:class:`~egac.algos.guided.GuideBlend`; None without the arc guide)."""
        self.mask = MaskCache(self.device)
        """Members' ``active`` as a ``(K,)`` device mask, None when all are."""
        self.written_out = self.CRITIC_LOSS_SCALE is not None and (
            self.WRITTEN_OUT_IN_FP32 or self.precision == "bf16")
        """Whether the twin critics' gradients are written out (module doc); SAC's policy
        gradients too where it is set."""
        self.compute_dtype = compute_dtype(self.precision)
        """The products' dtype in the written-out gradients (``algo.precision``)."""
        if self.written_out:
            twin = first.networks["critic"]
            if not isinstance(twin, TwinCritic):
                raise TypeError(f"a {self.ALGO} population: twin critics, got "
                                f"{type(twin).__name__}")
            names = self.param_names["critic"]
            self._critic_specs = (backprop.CriticSpec.of(twin.q1, names, "q1."),
                                  backprop.CriticSpec.of(twin.q2, names, "q2."))

    def add_group(self, name: str, per_member: list[list[Tensor]],
                  opts: Sequence[Adam] | None, lrs: Sequence[float]) -> None:
        """Stack parameter group ``name`` (each member's tensors) and, when it is trained
        (``opts``, each member's Adam over them), its Adam moments and step counts."""
        self.params[name] = stack(per_member)
        if opts is None:
            return
        self.exp_avg[name] = stack([o.exp_avg for o in opts])
        self.exp_avg_sq[name] = stack([o.exp_avg_sq for o in opts])
        self.steps[name] = stack([[o.step] for o in opts])[0]
        self.lr[name] = torch.tensor(list(lrs), dtype=torch.float64, device=self.device)

    # ------------------------------------------------------------------------ acting
    def act(self, obs: Tensor, global_step: int,
            acting: Sequence[bool] | None = None) -> Tensor:
        """Each member's own action on its envs: ``(K, n, obs_dim) -> (K, n, act_dim)``;
        zeros for members not ``acting`` (frozen ones: their NaN actor must not drive
        their envs)."""
        return act_one_by_one(self.members, obs, global_step, acting, self.act_dim)

    # ---------------------------------------------------------------------- learning
    def guide_inputs(self, batch: Batch, global_step: int,
                     active: Sequence[bool]) -> tuple[Tensor, ...]:
        """The arc guide's blend inputs of the ``active`` members whose guide is on
        (:func:`egac.population.learner.guide_inputs`); ``()`` when none is."""
        return guide_inputs(self.blends, batch, global_step, active)

    def blended(self, obs: Tensor, action: Tensor, tin: tuple[Tensor, ...]) -> Tensor:
        """``action`` ``(K, B, act_dim)`` inside the actor loss: μ(s) ⊕ E(s) (Eq. 4) for the
        members whose guide is on (``tin``'s mask), as their solo loss scores it; the
        action itself for the others and when ``tin`` is ``()``."""
        if not tin:
            return action
        a_e, eta, on = tin
        blend = next(b for b in self.blends if b is not None)  # the bound is shared
        return torch.where(on.view(-1, 1, 1), blend(obs, action, a_e, eta), action)

    def fn(self, module: nn.Module, names: list[str], params: list[Tensor]
           ) -> Callable[..., Any]:
        """Stacked ``module`` as a function of stacked ``params``, in ``algo.precision``
        (bf16: products under autocast, float32 outputs, as the solo ``mixed``)."""
        p = dict(zip(names, params, strict=True))
        return in_precision(lambda *args, **kwargs: functional_call(module, p, args, kwargs),
                            self.precision, self.device)

    def network(self, net: str, params: list[Tensor] | None = None) -> Callable[..., Any]:
        """Online network ``net`` of all members as a function of ``params`` (default:
        its current values, detached)."""
        if params is None:
            params = [p.detach() for p in self.params[net]]
        return self.fn(self.stacked[net], self.param_names[net], params)

    def target(self, net: str) -> Callable[..., Any]:
        """Target network ``net`` of all members, as it is now."""
        return self.fn(self.stacked_targets[net], self.param_names[net], self.targets[net])

    def critic_step(self, loss_q: Callable[..., Tensor], batch: Batch, q_target: Tensor,
                    mask: Tensor | None) -> Tensor:
        """One Adam step of the active members' twin critics on the solo loss
        ``loss_q(critic, batch, y)`` (TD3's or SAC's ``compute_loss_q``) to the TD target
        ``q_target`` ``(K, B)``; returns the ``(K,)`` losses. Where :attr:`written_out`
        (TD3's; SAC's in bf16), the gradients of that loss are written out
        (:func:`egac.population.backprop.twin_critic_grads`); elsewhere autograd
        differentiates ``loss_q`` vmapped over the members' values from the stacked
        critic."""
        pc = [p.detach() for p in self.params["critic"]]
        if self.written_out:
            assert self.CRITIC_LOSS_SCALE is not None
            grads, losses = backprop.twin_critic_grads(
                self._critic_specs, pc, batch.obs, batch.action, q_target,
                self.CRITIC_LOSS_SCALE, self.compute_dtype)
            self.adam("critic", grads, mask)
            return losses

        def critic_total(pc: list[Tensor]) -> tuple[Tensor, Tensor]:
            q1, q2 = self.network("critic", pc)(batch.obs, batch.action)
            losses = vmap(lambda q1, q2, y: loss_q(scored(q1, q2), batch, y))(
                q1, q2, q_target)
            return losses.sum(), losses.detach()

        grads, (_, losses) = grad_and_value(critic_total, has_aux=True)(pc)
        self.adam("critic", grads, mask)
        return losses

    @torch.no_grad()
    def adam(self, name: str, grads: list[Tensor], mask: Tensor | None) -> None:
        """:func:`egac.population.learner.masked_adam_` of group ``name`` for the active
        members at once, each with its learning rate. An inactive member's step count
        stays, so its next step is its own."""
        step = self.steps[name]
        step.add_(1 if mask is None else mask.to(step.dtype))
        masked_adam_(self.params[name], grads, self.exp_avg[name], self.exp_avg_sq[name],
                     step, self.lr[name], self.betas, self.eps, mask)

    @torch.no_grad()
    def soft_update(self, nets: Sequence[str], mask: Tensor | None) -> None:
        """Polyak step θ' ← τθ + (1 − τ)θ' of the targets of ``nets``, each member with its
        τ (Eq. 10-11); inactive members' targets stay."""
        for net in nets:
            masked_soft_update_(self.targets[net], self.params[net], self.tau, mask)

    # ------------------------------------------------------------------- the members
    def member_state_dict(self, k: int) -> dict[str, Any]:
        """Member ``k``'s state as its solo learner's ``state_dict()`` holds it (tensors
        copied out of the stacks, so a checkpoint holds only the member's rows)."""
        return tree_map(lambda x: x.clone() if isinstance(x, Tensor) else x,
                        self.members[k].state_dict())

    def load_member_state_dict(self, k: int, sd: dict[str, Any]) -> None:
        """Restore member ``k`` from its solo learner's state dict (a checkpoint's
        ``state["learner"]``): its own ``load_state_dict`` copies into its rows of the
        stacks in place; its update count is its critic's Adam step count (one critic step
        per update)."""
        self.members[k].load_state_dict(sd)
        self.n_updates[k] = int(self.bases[k].critic_opt.step.item())

    def act_metrics(self, k: int) -> dict[str, Tensor]:
        """Member ``k``'s acting metrics since the last call."""
        return self.members[k].act_metrics()
