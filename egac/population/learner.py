"""K DDPG or Eg-ac members whose updates run as one batched computation.

Each member is built exactly as the solo learner builds it (its class from
:func:`egac.config.make_learner`, so ``seeded_init(seed)``, its generators, its Eg-ac guide;
``+algo=ddpg guide=arc`` is the same learner as ``+algo=egac``), and
then its parameters, target copies and Adam moments are *moved into* tensors stacked along
a leading member axis: the member's own tensors become views of row k. The member objects
stay whole and current, so

- acting (:meth:`PopulationLearner.act`) is every member's solo ``act`` batched: one
  actor forward over the stacked weights, each member's warm-up draws, exploration noise
  g(t) and, for Eg-ac, η from its own generators and a^E from its own encourager, then
  the blend of Eq. 4 over all members' rows at once (member k acts as its solo learner,
  to the rounding of a batched product); members with the residual, jsrl or demos guide
  (egac/algos/guided.py) act one by one instead, each its solo guided ``act``, their
  update being DDPG's own;
- a member's checkpoint state is its own ``state_dict()``
  (:meth:`PopulationLearner.member_state_dict`), the solo format that ``resume=`` and
  :func:`egac.evaluate.load_policy` load.

The update of all members (Eq. 6-11, DDPG's, as :class:`egac.algos.td3.TD3` writes it) is
one computation over the stacked tensors, with the learners' own loss functions
(:func:`~egac.algos.td3.compute_q_target`, :func:`~egac.algos.td3.compute_loss_q`,
:func:`~egac.algos.td3.compute_loss_pi`) in one of two ways (``impl``):

- ``"vmap"``: :func:`torch.func.vmap` of the member's gradient step over ``functional_call``
  of the solo networks: every member computes what its solo learner computes;
- ``"bmm"``: batched products over stacked weights (``torch.baddbmm``), with the
  gradients of Eq. 7 and Eq. 8-9 written out by hand (egac/population/backprop.py:
  each weight's gradient in the weights' own layout, which autograd's is not, so Adam
  reads it in one linear pass; the Eg-ac blend differentiated by ``torch.func.vjp``);
  the TD targets through the networks' own forward with every ``nn.Linear`` a
  :class:`StackedLinear`.

What stays per member in Python: the draws from member generators (a generator is one
stream) — batch indices (egac/population/buffer.py), exploration noise and Eg-ac's η and
encourager inputs — and, uncompiled, the Adam and Polyak steps (one fused
``torch._fused_adam_`` and one ``_foreach_lerp_`` call per member on its rows, skipped for
an inactive member). Scalars the batched computations use are ``(K,)`` tensors
(``lr_actor``, ``lr_critic``, ``gamma``, ``tau``, ``noise_scale``), so members may differ
without a recompile; compiled, the whole update (gradients, Adam, Polyak) is one graph
with the activity mask as a tensor input. The others (θᴱ, ``eta_cap``, ``cutoff_step``,
the ARC ``schedule``, HRLP's ``mode`` and gains, ``learning_starts``) live in each
member's own objects, used by the uncompiled acting, reward shaping and draws. Which
members take an update is an activity mask (class doc): a member warming up to its own
``learning_starts`` or frozen after a failure is left exactly as it is.

Dropout is refused: it draws from the global torch RNG, one stream that K members cannot
split, so a member's dropout masks would depend on K and on its neighbours.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor, nn
from torch.func import functional_call, grad_and_value, vmap
from torch.utils._pytree import tree_map

from egac.algos.ddpg import DDPG
from egac.algos.functional import Step, bias_corrections, compute_dtype, in_precision
from egac.algos.guide import joint_blend
from egac.algos.guided import ArcGuide, Guided
from egac.algos.td3 import compute_loss_pi, compute_loss_q, compute_q_target
from egac.buffer import Batch
from egac.checks import ConfigError
from egac.config import Config, make_learner
from egac.population import backprop
from egac.sim.obs import arm_position

POPULATION_ALGOS = ("ddpg", "egac", "sac", "td3")
"""The learners a population trains: SAC and TD3 in egac/population/sac.py and td3.py."""
IMPLS = ("vmap", "bmm")


class StackedLinear(nn.Module):
    """``nn.Linear`` of K members: ``x (K, B, in) -> (K, B, out)`` with weight
    ``(K, out, in)`` and bias ``(K, out)`` (named as ``nn.Linear``'s, so stacked parameter
    dicts fit), one ``baddbmm``."""

    def __init__(self, linear: nn.Linear, k: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(linear.weight.detach().expand(k, -1, -1).clone())
        self.bias = nn.Parameter(linear.bias.detach().expand(k, -1).clone())

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))


def stacked_module(net: nn.Module, k: int) -> nn.Module:
    """A copy of ``net`` whose ``nn.Linear`` s are :class:`StackedLinear`: its own forward,
    on a leading member axis."""
    out = copy.deepcopy(net)
    for parent in list(out.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.Linear):
                setattr(parent, name, StackedLinear(child, k))
    return out


def _as_function(module: nn.Module, params: dict[str, Tensor]) -> Callable[..., Any]:
    return lambda *inputs: functional_call(module, params, inputs)


def stack(per_member: list[list[Tensor]]) -> list[Tensor]:
    """Stack member tensors ``i`` into ``(K, ...)`` and make each member's tensor a view of
    its row, so the member objects see every update in place."""
    stacked = []
    for i in range(len(per_member[0])):
        s = torch.stack([m[i].detach() for m in per_member]).contiguous()
        for k, m in enumerate(per_member):
            m[i].data = s[k]
        stacked.append(s)
    return stacked


def keep(mask: Tensor | None, new: Tensor, old: Tensor) -> Tensor:
    """``new`` for active members, ``old`` for the others (mask ``(K,)``; None: all)."""
    if mask is None:
        return new
    return torch.where(mask.view((-1,) + (1,) * (new.dim() - 1)), new, old)


class MaskCache:
    """``active`` (K bools) as a bool tensor on the device, viewed as ``shape``, or None
    when all are set and ``none_when_all``; cached, since the set changes a few times a
    run, so the copy to the device is rare."""

    def __init__(self, device: torch.device | str, shape: tuple[int, ...] = (-1,),
                 none_when_all: bool = True) -> None:
        self.device, self.shape, self.none_when_all = device, shape, none_when_all
        self._cache: dict[tuple[bool, ...], Tensor] = {}

    def __call__(self, active: Sequence[bool]) -> Tensor | None:
        key = tuple(bool(a) for a in active)
        if self.none_when_all and all(key):
            return None
        if key not in self._cache:
            self._cache[key] = torch.tensor(key, device=self.device).view(self.shape)
        return self._cache[key]


@torch.no_grad()
def masked_adam_(params: list[Tensor], grads: list[Tensor], exp_avg: list[Tensor],
                 exp_avg_sq: list[Tensor], step: Tensor, lr: Tensor, betas: tuple[float, float],
                 eps: float, mask: Tensor | None) -> None:
    """Adam over stacked ``(K, ...)`` tensors in place, each member with its learning rate
    ``lr (K,)`` and its (already counted) ``step (K,)``: the arithmetic of
    :func:`egac.algos.functional.adam_step`, the bias corrections in float64 as there, kept
    only where ``mask`` is set. Inductor fuses it into a pass or two."""
    b1, b2 = betas
    # Once per member, not in every vector of every loop below.
    step_size, bc2_sqrt = bias_corrections(lr, step, betas, torch.float32)
    for p, g, m, v in zip(params, grads, exp_avg, exp_avg_sq, strict=True):
        shape = (-1,) + (1,) * (p.dim() - 1)
        m_new = m.lerp(g, 1.0 - b1)
        v_new = (v * b2).addcmul_(g, g, value=1.0 - b2)
        p_new = p - step_size.view(shape) * (m_new / (v_new.sqrt()
                                                      / bc2_sqrt.view(shape)).add_(eps))
        m.copy_(keep(mask, m_new, m))
        v.copy_(keep(mask, v_new, v))
        p.copy_(keep(mask, p_new, p))


@torch.no_grad()
def masked_soft_update_(targets: list[Tensor], params: list[Tensor], tau: Tensor,
                        mask: Tensor | None) -> None:
    """Polyak step θ' ← τθ + (1 − τ)θ' (Eq. 10-11) over stacked tensors, each member with
    its ``tau (K,)``; targets of inactive members stay."""
    for t, p in zip(targets, params, strict=True):
        t.copy_(keep(mask, t.lerp(p, tau.view((-1,) + (1,) * (p.dim() - 1))), t))


class PopulationLearner:
    """K members of one algorithm (DDPG or Eg-ac), stacked.

    Args:
        cfgs: the members' validated configs (same ``algo.name`` and network shapes;
            :func:`egac.population.trainer.check_population` checks the rest).
        obs_dim, act_dim, action_bound: as the solo learners'.
        device: where everything lives.
        impl: ``"vmap"`` or ``"bmm"`` (module doc).

    ``act(obs (K, n, obs_dim), global_step, acting) -> (K, n, act_dim)``;
    ``update(batch, global_step, active)`` with a stacked :class:`~egac.buffer.Batch`
    (``(K, B, ...)``) returns detached ``(K,)`` ``critic_loss`` and ``actor_loss``.

    Activity masks: ``active`` (K host bools; ``None`` is all) says which members take
    this update. An inactive member — one still warming up to its own
    ``algo.learning_starts``, or one frozen after going non-finite — draws nothing from
    its generators, and its parameters, targets, Adam moments and step count are left
    exactly as they were: uncompiled, its Adam and Polyak steps are not run; compiled,
    ``torch.where`` over the ``(K,)`` mask keeps its old values (a NaN member's gradients
    cannot leak into them, as ``0 · NaN`` would in a masked lerp). The mask is on the host
    because which generators draw is decided in Python.
    """

    def __init__(self, cfgs: Sequence[Config], obs_dim: int, act_dim: int,
                 action_bound: float, device: torch.device, impl: str = "bmm") -> None:
        name = cfgs[0].algo.name
        if name not in POPULATION_ALGOS:
            raise ConfigError(f"algo.name: populations train {', '.join(POPULATION_ALGOS)}, "
                              f"got {name!r}")
        if impl not in IMPLS:
            raise ValueError(f"impl: must be one of {', '.join(IMPLS)}, got {impl!r}")
        for c in cfgs:
            if c.algo.dropout != 0:
                raise ConfigError(
                    f"algo.dropout: must be 0 in a population, got {c.algo.dropout} (seed "
                    f"{c.seed}): dropout draws from the global torch RNG, one stream that the "
                    "members cannot split, so a member's masks would depend on its neighbours")
        self.k = k = len(cfgs)
        self.precision = cfgs[0].algo.precision
        self.impl = impl
        self.device = device
        self.act_dim = act_dim
        self.members = [make_learner(c.algo, obs_dim, act_dim, action_bound, device, c.seed)
                        for c in cfgs]
        # Eg-ac, or DDPG with guide=arc (the same learner): acting with the arc guide is
        # batched below. The other guides (residual, jsrl, demos) act member by member,
        # each its solo ``act`` (their update is DDPG's own, batched as any).
        self._member_acting = any(isinstance(m, Guided) and not isinstance(m.guide, ArcGuide)
                                  for m in self.members)
        self.ddpgs: list[DDPG] = [m.base if isinstance(m, Guided) else m  # type: ignore[misc]
                                  for m in self.members]
        first = self.ddpgs[0]
        self.param_names = first.param_names
        self.nets = {"actor": first.actor, "critic": first.critic}
        self.target_nets = {"actor": first.actor_target, "critic": first.critic_target}
        self.params: dict[str, list[Tensor]] = {}
        self.targets: dict[str, list[Tensor]] = {}
        self.exp_avg: dict[str, list[Tensor]] = {}
        self.exp_avg_sq: dict[str, list[Tensor]] = {}
        self.steps: dict[str, Tensor] = {}
        for net in ("actor", "critic"):
            self.params[net] = stack([list(d.networks[net].parameters())
                                            for d in self.ddpgs])
            self.targets[net] = stack([list(d.targets[net].parameters())
                                             for d in self.ddpgs])
            opts = [getattr(d, f"{net}_opt") for d in self.ddpgs]
            self.exp_avg[net] = stack([o.exp_avg for o in opts])
            self.exp_avg_sq[net] = stack([o.exp_avg_sq for o in opts])
            self.steps[net] = stack([[o.step] for o in opts])[0]
        self.betas = (first.actor_opt.beta1, first.actor_opt.beta2)
        self.eps = first.actor_opt.eps
        f64 = dict(dtype=torch.float64, device=device)
        self.lr = {"actor": torch.tensor([c.algo.lr_actor for c in cfgs], **f64),
                   "critic": torch.tensor([c.algo.lr_critic for c in cfgs], **f64)}
        f32 = dict(dtype=torch.float32, device=device)
        self.gamma = torch.tensor([c.algo.gamma for c in cfgs], **f32)
        self.tau = torch.tensor([c.algo.tau for c in cfgs], **f32)
        self.guides = [d.action_transform for d in self.ddpgs]
        self._blend = self.guides[0]
        if impl == "bmm":
            # Only the TD targets run a stacked module; the online networks' forward and
            # gradients are written out (egac/population/backprop.py).
            self.stacked_targets = {n: stacked_module(m, k) for n, m in self.target_nets.items()}
            self._actor_spec = backprop.ActorSpec.of(first.actor, self.param_names["actor"])
            self._critic_spec = backprop.CriticSpec.of(first.critic, self.param_names["critic"])
            self._dt = compute_dtype(self.precision)
        self.lr_host = {"actor": [c.algo.lr_actor for c in cfgs],
                        "critic": [c.algo.lr_critic for c in cfgs]}
        self.tau_host = [c.algo.tau for c in cfgs]
        # Each member's rows of the stacks (views), for the eager member-by-member steps.
        self._rows = {net: [([x[i] for x in self.params[net]], [x[i] for x in self.exp_avg[net]],
                             [x[i] for x in self.exp_avg_sq[net]]) for i in range(k)]
                      for net in ("actor", "critic")}
        self._param_rows = [[x[i] for net in ("actor", "critic") for x in self.params[net]]
                            for i in range(k)]
        self._target_rows = [[x[i] for net in ("actor", "critic") for x in self.targets[net]]
                             for i in range(k)]
        self._all_active = torch.ones(k, dtype=torch.bool, device=device)
        self._update_step = Step(self._compiled_update, "population update",
                                 cfgs[0].algo.compile)
        self.n_updates = [0] * k
        """Each member's update count (its solo learner's ``n_updates``)."""
        self._last_actor_loss = torch.zeros(k, device=device)
        self._mask = MaskCache(device)
        """Members' ``active`` as a ``(K,)`` device mask, None when all are."""
        self._host_mask = MaskCache(device, (-1, 1, 1), none_when_all=False)
        """A host ``(K,)`` bool pattern as a ``(K, 1, 1)`` device tensor (acting)."""
        self.action_bound = float(action_bound)
        self._obs_scale = first.actor.obs_scale
        self._learning_starts = [c.algo.learning_starts for c in cfgs]
        self._noise_uniform = [c.algo.noise == "uniform" for c in cfgs]
        self._noise_scale = [float(c.algo.noise_scale) for c in cfgs]
        self._noise_scale_t = torch.tensor(self._noise_scale, **f32).view(-1, 1, 1)
        self._eta_sum = torch.zeros(k, device=device)
        self._share_sum = torch.zeros(k, device=device)
        self._act_count = [0] * k

    # ------------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: Tensor, global_step: int,
            acting: Sequence[bool] | None = None) -> Tensor:
        """Each member's own action on its envs: ``(K, n, obs_dim) -> (K, n, act_dim)``;
        zeros for members not ``acting`` (frozen ones: their NaN actor must not drive
        their envs, and their generators are no one's concern any more).

        What member k's solo ``act`` computes, batched: μ(s) of every member in one
        chain of batched products over the stacked actor weights (the solo actor's eval
        forward, :meth:`egac.nets.Actor.act`; ``baddbmm`` for its ``addmm``, so equal to
        rounding); each member's draws from its own generators, in its solo order — the
        warm-up action before its own ``learning_starts``, else its noise g(t), and for
        Eg-ac η at its own cap (:meth:`egac.algos.guide.ARC.sample`); each Eg-ac member's
        own encourager (its state of e(k−1)); then the blend of Eq. 4 over all K·n rows
        at once, kept for the members whose guide is on at this step. Members with the
        residual, jsrl or demos guide act one by one, each its solo guided ``act``."""
        k, n = self.k, obs.shape[1]
        acting = [True] * k if acting is None else list(acting)
        if self._member_acting:
            return act_one_by_one(self.members, obs, global_step, acting, self.act_dim)
        warm = [a and global_step < s for a, s in zip(acting, self._learning_starts,
                                                      strict=True)]
        policy = [a and not w for a, w in zip(acting, warm, strict=True)]
        draws = []
        for i, d in enumerate(self.ddpgs):
            if warm[i] or (policy[i] and self._noise_scale[i] != 0.0):
                draw = torch.rand if warm[i] or self._noise_uniform[i] else torch.randn
                draws.append(draw(n, self.act_dim, generator=d.generator, device=self.device))
            else:
                draws.append(obs.new_zeros(n, self.act_dim))
        u = torch.stack(draws)
        two = 2.0 * u - 1.0
        a_mu = two * self.action_bound  # the warm-up action
        if any(policy):
            mu = self._actor_act(obs)
            noise = torch.where(self._host_mask(self._noise_uniform), two * self._noise_scale_t,
                                self._noise_scale_t * u)
            a_mu = torch.where(self._host_mask(warm), a_mu,
                               (mu + noise).clamp_(-self.action_bound, self.action_bound))
        a = a_mu
        if self._blend is not None:
            a = self._guided(obs, a_mu, global_step, acting)
        return torch.where(self._host_mask(acting), a, torch.zeros_like(a))

    def _actor_act(self, obs: Tensor) -> Tensor:
        """μ(s) of every member ``(K, n, act_dim)``, :meth:`egac.nets.Actor.act` with
        ``baddbmm`` over the stacked weights."""
        ps = self.params["actor"]
        h = obs / self._obs_scale
        for i in range(0, len(ps) - 2, 2):
            h = torch.baddbmm(ps[i + 1].unsqueeze(1), h, ps[i].transpose(1, 2)).relu_()
        h = torch.baddbmm(ps[-1].unsqueeze(1), h, ps[-2].transpose(1, 2))
        return h.tanh_().mul_(self.action_bound)

    def _guided(self, obs: Tensor, a_mu: Tensor, global_step: int,
                acting: Sequence[bool]) -> Tensor:
        """Eg-ac's executed action A = a^μ ⊕ a^E (Eq. 4) of every acting member, as
        :meth:`egac.algos.guided.ArcGuide.act` makes it, and its ``guide/*`` sums."""
        k, n = self.k, obs.shape[1]
        a_e, eta, on = [], [], []
        zero_eta = obs.new_zeros(n, 5)
        for i, m in enumerate(self.members):
            if not acting[i]:
                a_e.append(obs.new_zeros(n, self.act_dim))
                eta.append(zero_eta)
                on.append(False)
                continue
            guide = m.guide
            a_e.append(guide.encourager(obs[i]))  # keeps e(k) for ė at the next step
            cap = guide.arc.cap_at(global_step)
            on.append(cap != 0.0)
            eta.append(guide.arc.sample(n, cap, obs.device, obs.dtype) if cap != 0.0
                       else zero_eta)
        if not any(on):
            return a_mu
        a_e_t, eta_t = torch.stack(a_e), torch.stack(eta)
        on_t = self._host_mask(on)
        a = torch.where(on_t, joint_blend(arm_position(obs), a_mu, a_e_t, eta_t,
                                          self.action_bound), a_mu)
        # As ArcGuide.act: η's mean and the encourager's share of A, per member.
        d = a_e_t - a_mu
        share = ((a - a_mu) * d).sum(-1) / (d * d).sum(-1).clamp_min(1e-12)
        on_f = on_t.view(k).to(obs.dtype)
        self._eta_sum += eta_t.mean((1, 2)) * on_f
        self._share_sum += share.clamp(0.0, 1.0).mean(-1) * on_f
        for i, o in enumerate(on):
            self._act_count[i] += o
        return a

    # ---------------------------------------------------------------------- learning
    def _fn(self, net: str, params: list[Tensor], target: bool = False) -> Callable[..., Any]:
        """Network ``net`` of all members as a function of stacked ``params`` (bmm: the
        target networks only, the TD target's forward), or of one member's (vmap)."""
        names = self.param_names[net]
        if self.impl == "bmm":
            if not target:
                raise ValueError("impl=bmm: the online networks run in backprop.py")
            module = self.stacked_targets[net]
        else:
            module = (self.target_nets if target else self.nets)[net]
        # algo.precision=bf16: the products in bf16, outputs back in float32 (as solo).
        return in_precision(_as_function(module, dict(zip(names, params, strict=True))),
                            self.precision, self.device)

    def _critic_grads(self, pc: list[Tensor], pat: list[Tensor], pct: list[Tensor],
                      batch: Batch) -> tuple[list[Tensor], Tensor]:
        """∇ of Eq. 7 (TD target Eq. 6) for every member, and its ``(K,)`` values."""
        if self.impl == "bmm":
            # Eq. 6 for all members, then the hand-written gradient of Eq. 7 (backprop.py).
            with torch.no_grad():
                y = compute_q_target(self._fn("actor", pat, True), self._fn("critic", pct, True),
                                     batch, self.gamma.unsqueeze(-1))
            return backprop.critic_grads(self._critic_spec, pc, batch.obs, batch.action, y,
                                         self._dt)

        def member(pc, pat, pct, obs, action, reward, next_obs, terminated, gamma):
            b = Batch(obs, action, reward, next_obs, terminated)
            y = compute_q_target(self._fn("actor", pat, True), self._fn("critic", pct, True),
                                 b, gamma)
            return grad_and_value(lambda p: compute_loss_q(self._fn("critic", p), b, y))(pc)

        return vmap(member)(pc, pat, pct, *_fields(batch), self.gamma)

    def _actor_grads(self, pa: list[Tensor], pc: list[Tensor], obs: Tensor,
                     tin: tuple[Tensor, ...]) -> tuple[list[Tensor], Tensor]:
        """∇ of Eq. 8-9 for every member (through the guide's blend where it is on)."""
        if self.impl == "bmm":
            # The hand-written gradient of Eq. 8-9 (backprop.py), through the blend's vjp.
            transform = (lambda mu: self._masked_blend(obs, mu, *tin)) if tin else None
            return backprop.actor_grads(self._actor_spec, self._critic_spec, pa, pc, obs,
                                        transform, self._dt)
        transform = self._masked_blend if tin else None

        def member(pa, pc, obs, *tin):
            return grad_and_value(lambda p: compute_loss_pi(
                self._fn("actor", p), self._fn("critic", pc), obs, transform, tin or None))(pa)

        return vmap(member)(pa, pc, obs, *tin)

    def _masked_blend(self, obs: Tensor, mu: Tensor, a_e: Tensor, eta: Tensor,
                      on: Tensor) -> Tensor:
        """The guide's blend μ(s) ⊕ E(s) for members whose guide is on, μ(s) for the others
        (a solo Eg-ac past its cutoff takes DDPG's loss)."""
        if self.impl == "bmm":
            on = on.view(-1, 1, 1)
        return torch.where(on, self._blend(obs, mu, a_e, eta), mu)

    @torch.no_grad()
    def _adam_members(self, net: str, grads: list[Tensor], active: Sequence[bool]) -> None:
        """Eager Adam: each active member's step on its own rows, one ``torch._fused_adam_``
        call per member (one pass over p, g, m, v, where the stacked element-wise ops made
        nine), with its own learning rate as its solo Adam has it. An inactive member is
        not touched at all (nor its step count), so its next step is its own."""
        b1, b2 = self.betas
        step = self.steps[net]
        step.add_(1 if all(active) else self._mask(active).to(step.dtype))
        # The fused kernel walks memory linearly: autograd's transposed gradients (vmap's)
        # are copied; bmm's hand-written ones are already contiguous (a no-op here).
        rows = [g.contiguous().unbind(0) for g in grads]
        for k, on in enumerate(active):
            if on:
                p, m, v = self._rows[net][k]
                torch._fused_adam_(p, [g[k] for g in rows], m, v, [], [step[k]] * len(p),
                                   lr=self.lr_host[net][k], beta1=b1, beta2=b2,
                                   weight_decay=0.0, eps=self.eps, amsgrad=False,
                                   maximize=False)

    @torch.no_grad()
    def _soft_update_members(self, active: Sequence[bool]) -> None:
        """Eager Polyak step θ' ← τθ + (1 − τ)θ' (Eq. 10-11) of each active member's
        targets, its solo ``_foreach_lerp_`` with its own τ; inactive members' stay."""
        for k, on in enumerate(active):
            if on:
                torch._foreach_lerp_(self._target_rows[k], self._param_rows[k],
                                     self.tau_host[k])

    @torch.no_grad()
    def _adam_stacked(self, net: str, grads: list[Tensor], mask: Tensor) -> None:
        """Adam of all members over the stacked tensors, for the compiled update
        (:func:`masked_adam_`), kept only where ``mask`` (``(K,)`` bool) is set."""
        step = self.steps[net]
        step.copy_(step + mask.to(step.dtype))
        masked_adam_(self.params[net], grads, self.exp_avg[net], self.exp_avg_sq[net], step,
                     self.lr[net], self.betas, self.eps, mask)

    @torch.no_grad()
    def _soft_update_stacked(self, mask: Tensor) -> None:
        """Polyak step of all members' targets over the stacked tensors, each member with
        its τ (``(K,)``), kept only where ``mask`` is set (for the compiled update)."""
        for net in ("actor", "critic"):
            masked_soft_update_(self.targets[net], self.params[net], self.tau, mask)

    def _compiled_update(self, mask: Tensor, batch: Batch, tin: tuple[Tensor, ...]
                         ) -> tuple[Tensor, Tensor]:
        """The whole update of all members as one graph (``algo.compile``): critic step,
        actor step on the stepped critic, Polyak step, each masked by ``mask``."""
        grads, loss_q = self._critic_grads(self.params["critic"], self.targets["actor"],
                                           self.targets["critic"], batch)
        self._adam_stacked("critic", grads, mask)
        critic_now = [p.detach() for p in self.params["critic"]]
        grads, loss_pi = self._actor_grads(self.params["actor"], critic_now, batch.obs, tin)
        self._adam_stacked("actor", grads, mask)
        self._soft_update_stacked(mask)
        return loss_q.detach(), loss_pi.detach()

    def update(self, batch: Batch, global_step: int,
               active: Sequence[bool] | None = None) -> dict[str, Tensor]:
        """One DDPG update of the ``active`` members (all when ``None``; class doc), as
        :meth:`egac.algos.td3.TD3._update` orders it: critic step, actor step on the
        stepped critic, Polyak step (Eq. 6-11). Detached ``(K,)`` metrics, 0 for the
        inactive members (so that summing them over updates stays finite).

        Compiled (``algo.compile``), the update is one graph whose inputs are all tensors
        (the activity mask too, all ``True`` when ``None``), so neither the members'
        scalars nor which of them are active make a second graph; uncompiled, the
        gradients are one batched computation and Adam and Polyak steps run member by
        member on their rows (:meth:`_adam_members`)."""
        active = [True] * self.k if active is None else list(active)
        mask = self._mask(active)
        tin = guide_inputs(self.guides, batch, global_step, active)
        if self._update_step.compiled:
            loss_q, loss_pi = self._update_step(
                self._all_active if mask is None else mask, batch, tin)
        else:
            grads, loss_q = self._critic_grads(self.params["critic"], self.targets["actor"],
                                               self.targets["critic"], batch)
            self._adam_members("critic", grads, active)
            critic_now = [p.detach() for p in self.params["critic"]]
            grads, loss_pi = self._actor_grads(self.params["actor"], critic_now, batch.obs,
                                               tin)
            self._adam_members("actor", grads, active)
            self._soft_update_members(active)
            loss_q, loss_pi = loss_q.detach(), loss_pi.detach()
        for k, a in enumerate(active):
            self.n_updates[k] += a
        self._last_actor_loss = keep(mask, loss_pi, self._last_actor_loss)
        if mask is not None:
            loss_q, loss_pi = (torch.where(mask, x, torch.zeros_like(x)) for x in (loss_q, loss_pi))
        return {"critic_loss": loss_q, "actor_loss": loss_pi}

    # ------------------------------------------------------------------- the members
    def member_state_dict(self, k: int) -> dict[str, Any]:
        """Member ``k``'s learner state as its solo learner's ``state_dict()`` holds it
        (tensors copied out of the stacks, so a checkpoint holds only the member's rows)."""
        d = self.ddpgs[k]
        d.n_updates = self.n_updates[k]
        if self.n_updates[k]:
            d._last_actor_loss = self._last_actor_loss[k].clone()
        return tree_map(lambda x: x.clone() if isinstance(x, Tensor) else x,
                        self.members[k].state_dict())

    def load_member_state_dict(self, k: int, sd: dict[str, Any]) -> None:
        """Restore member ``k`` from its solo learner's state dict (a checkpoint's
        ``state["learner"]``): the member's own ``load_state_dict`` copies into its rows
        of the stacks in place, and its update count and last actor loss come along."""
        self.members[k].load_state_dict(sd)
        d = self.ddpgs[k]
        self.n_updates[k] = d.n_updates
        self._last_actor_loss[k] = d._last_actor_loss.to(self.device)

    def act_metrics(self, k: int) -> dict[str, Tensor]:
        """Member ``k``'s acting metrics since the last call (Eg-ac's ``guide/*``, as
        :meth:`egac.algos.egac.EgAC.act_metrics` gives them; none for DDPG)."""
        if self._member_acting:
            return self.members[k].act_metrics()
        if self._blend is None:
            return {}
        count = max(self._act_count[k], 1)
        out = {"guide/eta_mean": (self._eta_sum[k] / count).detach(),
               "guide/encourager_share": (self._share_sum[k] / count).detach()}
        self._eta_sum[k] = 0.0
        self._share_sum[k] = 0.0
        self._act_count[k] = 0
        return out


def act_one_by_one(members: Sequence[Any], obs: Tensor, global_step: int,
                   acting: Sequence[bool] | None, act_dim: int) -> Tensor:
    """Each member's own solo ``act`` on its envs: ``(K, n, obs_dim) -> (K, n, act_dim)``;
    zeros for members not ``acting`` (frozen ones: their NaN actor must not drive their
    envs)."""
    return torch.stack([m.act(obs[k], global_step) if acting is None or acting[k]
                        else obs.new_zeros(obs.shape[1], act_dim)
                        for k, m in enumerate(members)])


def guide_inputs(blends: Sequence[Any], batch: Batch, global_step: int,
                 active: Sequence[bool]) -> tuple[Tensor, ...]:
    """Each active guided member's blend inputs for one update (a^E, η from its own ARC
    generator, at its own cap, schedule and cutoff: :meth:`egac.algos.guided.GuideBlend.
    inputs` on its rows of the stacked ``batch``), stacked ``(K, B, 3)`` and ``(K, B, 5)``,
    with the ``(K,)`` mask of members whose guide is on; ``()`` when none is. ``blends``:
    each member's :class:`~egac.algos.guided.GuideBlend`, or None (no arc guide)."""
    got = [g.inputs(Batch(*(f[k] for f in _fields(batch))), global_step)
           if g is not None and active[k] else None for k, g in enumerate(blends)]
    if all(x is None for x in got):
        return ()
    b = batch.obs.shape[1]
    zeros = (batch.obs.new_zeros(b, 3), batch.obs.new_zeros(b, 5))
    a_e = torch.stack([x[0] if x is not None else zeros[0] for x in got])
    eta = torch.stack([x[1] if x is not None else zeros[1] for x in got])
    on = torch.tensor([x is not None for x in got], device=batch.obs.device)
    return a_e, eta, on


def _fields(batch: Batch) -> tuple[Tensor, ...]:
    return batch.obs, batch.action, batch.reward, batch.next_obs, batch.terminated
