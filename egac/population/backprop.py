"""The DDPG / Eg-ac population update's gradients, written out by hand over stacked weights.

Autograd differentiates ``x Wᵀ`` (the batched ``nn.Linear``) by forming ∂W as ``xᵀ g`` and
transposing it, so every weight gradient it returns is a transposed ``(K, out, in)`` view;
Adam then reads it across its rows (Inductor's fused Adam with one scalar load per element,
the eager fused Adam only after a ``contiguous()`` copy), which made the optimiser step
cost about twice its arithmetic (benchmarks/RESULTS.md, "Where the time beyond the floor
goes"). Here the backward of each layer is written as the products it is:

- ∂W = gᵀ x (``bmm(g.transpose(1, 2), x)``: ``(K, out, in)``, in the weights' own layout),
  ∂b = Σ_batch g, ∂x = g W;
- ReLU: ``threshold_backward`` of the layer's output (the formula autograd uses);
- the critic's concatenation: the input gradient split at the state branch's width;
- the bounds: Q = q_b·tanh(q / q_b) and μ = b·tanh(z), through ``tanh_backward``;
- SAC's squashed Gaussian policy (:func:`gaussian_policy`): a = b·tanh(m + σε) and its
  log-density, differentiated by hand from the two heads' float32 outputs down (bf16 only;
  SAC's fp32 population keeps autograd's, egac/population/stacked.py).

Only what the update needs is computed: the critic step differentiates Eq. 7 with respect
to the critic's weights; the actor step (Eq. 8-9) differentiates −Q(s, a) with respect to
the action alone (the critic is held, so its state branch is only run forward), carries that
through the Eg-ac blend μ(s) ⊕ E(s) with :func:`torch.func.vjp` (the blend's IK / FK is the
one part not written out here), then through the actor. Each step is the kernel autograd
runs for it, in autograd's order, so the gradients are autograd's on the same stacked
forward bit for bit on CPU (tests/test_population_backprop.py; tests/test_guided.py's
recorded Eg-ac population, trained before this module existed, is reproduced exactly).

``algo.precision=bf16``: the weights are cast to bfloat16 once per pass, products and
activations run in bfloat16 (as under autocast), the network outputs, the loss and every
gradient handed to Adam are float32.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from egac.nets import Actor, Critic, SquashedGaussianActor

Tape = list[tuple[Tensor, Tensor, Tensor | None]]
"""Per layer: its input ``x``, its weight in the compute dtype, its ReLU output (None for
a layer without ReLU, the heads)."""
CriticTape = tuple[Tape, Tape, Tape, Tape, int]
"""The tapes of a critic's state branch, action branch, joint layers and head, and the
width of the state part of its concatenation."""


def _linear_indices(module: nn.Module, prefix: str, names: Sequence[str]) -> list[int]:
    """Where in ``names`` the weights of the ``nn.Linear`` s of ``module`` (a sequential
    under ``prefix``, or a single linear named ``prefix``) are; each bias follows its
    weight."""
    if isinstance(module, nn.Linear):
        found = [f"{prefix}.weight"]
    else:
        found = [f"{prefix}.{n}.weight" for n, m in module.named_children()
                 if isinstance(m, nn.Linear)]
    idx = [list(names).index(n) for n in found]
    for i in idx:
        if names[i + 1] != names[i][: -len("weight")] + "bias":
            raise ValueError(f"{names[i]}: its bias does not follow it in the parameter list")
    return idx


def _forward(ps: Sequence[Tensor], layers: Sequence[int], x: Tensor, dt: torch.dtype,
             tape: Tape, relu: bool = True) -> Tensor:
    """The layers ``layers`` (weight indices into ``ps``) on ``x (K, B, in)``, each
    ``relu(x Wᵀ + b)`` (``relu=False``: no ReLU), recorded on ``tape``."""
    for i in layers:
        w = ps[i].to(dt)
        y = torch.baddbmm(ps[i + 1].to(dt).unsqueeze(1), x, w.transpose(1, 2))
        if relu:
            y = y.relu()
        tape.append((x, w, y if relu else None))
        x = y
    return x


def _backward(tape: Tape, layers: Sequence[int], g: Tensor, grads: list[Tensor] | None,
              need_input: bool) -> Tensor | None:
    """Back through the layers recorded on ``tape`` (their weight indices ``layers``) from
    ``g``, the gradient at their output: each layer's ∂W = gᵀx and ∂b into ``grads`` (float32;
    None: weight gradients not wanted), and the gradient at the first layer's input when
    ``need_input`` (else None; without layers, ``g`` itself)."""
    for j in range(len(layers) - 1, -1, -1):
        x, w, y = tape[j]
        if y is not None:
            g = torch.ops.aten.threshold_backward(g, y, 0)
        if grads is not None:
            i = layers[j]
            grads[i] = torch.bmm(g.transpose(1, 2), x).float()
            grads[i + 1] = g.sum(1).float()
        if j == 0 and not need_input:
            return None
        g = torch.bmm(g, w)
    return g


@dataclass(frozen=True)
class CriticSpec:
    """Where a :class:`~egac.nets.Critic` 's layers are in its parameter list, and its
    input scales and output bound."""

    state: list[int]
    action: list[int]
    joint: list[int]
    head: int
    obs_scale: float
    action_scale: float
    q_bound: float | None
    n_params: int

    @classmethod
    def of(cls, critic: nn.Module, names: Sequence[str], prefix: str = "") -> CriticSpec:
        """``critic``'s layers in ``names``, where its parameters are named ``prefix`` +
        the critic's own names (``"q1."``: the first of a
        :class:`~egac.nets.TwinCritic`'s, whose list ``names`` is)."""
        if not isinstance(critic, Critic):
            raise TypeError(f"hand-written backward: a Critic, got {type(critic).__name__}")
        return cls(_linear_indices(critic.state_branch, f"{prefix}state_branch", names),
                   _linear_indices(critic.action_branch, f"{prefix}action_branch", names),
                   _linear_indices(critic.joint, f"{prefix}joint", names),
                   _linear_indices(critic.head, f"{prefix}head", names)[0], critic.obs_scale,
                   critic.action_scale, critic.q_bound, len(names))


@dataclass(frozen=True)
class ActorSpec:
    """Where an :class:`~egac.nets.Actor` 's layers are in its parameter list."""

    trunk: list[int]
    head: int
    obs_scale: float
    bound: float
    n_params: int

    @classmethod
    def of(cls, actor: nn.Module, names: Sequence[str]) -> ActorSpec:
        if not isinstance(actor, Actor):
            raise TypeError(f"hand-written backward: an Actor, got {type(actor).__name__}")
        return cls(_linear_indices(actor.trunk, "trunk", names),
                   _linear_indices(actor.head, "head", names)[0], actor.obs_scale,
                   actor.action_bound, len(names))


def _critic_forward(spec: CriticSpec, pc: Sequence[Tensor], obs: Tensor, action: Tensor,
                    dt: torch.dtype) -> tuple[Tensor, Tensor | None, CriticTape]:
    """Q(s, a) of every member ``(K, B)`` float32 as :class:`~egac.nets.Critic` computes it,
    tanh(q / q_b) (None without a bound) and its tapes."""
    ts: Tape = []
    ta: Tape = []
    tj: Tape = []
    th: Tape = []
    s = _forward(pc, spec.state, (obs / spec.obs_scale).to(dt), dt, ts)
    a = _forward(pc, spec.action, (action / spec.action_scale).to(dt), dt, ta)
    h = _forward(pc, spec.joint, torch.cat([s, a], dim=-1), dt, tj)
    q = _forward(pc, [spec.head], h, dt, th, relu=False).float().squeeze(-1)
    tapes = (ts, ta, tj, th, s.shape[-1])
    if spec.q_bound is None:
        return q, None, tapes
    t = torch.tanh(q / spec.q_bound)
    return spec.q_bound * t, t, tapes


def _critic_backward(spec: CriticSpec, tapes: CriticTape, t: Tensor | None, g_q: Tensor,
                     dt: torch.dtype, grads: list[Tensor] | None) -> Tensor | None:
    """From ∂L/∂Q ``(K, B)``: the critic's weight gradients into ``grads`` (None: not
    wanted, and then the gradient at the action input is returned, else None)."""
    ts, ta, tj, th, width = tapes
    if t is not None:
        # d[q_b tanh(q / q_b)]/dq with autograd's own kernels and order (the same bits).
        g_q = torch.ops.aten.tanh_backward(g_q * spec.q_bound, t) / spec.q_bound
    g = _backward(th, [spec.head], g_q.unsqueeze(-1).to(dt), grads, True)
    g = _backward(tj, spec.joint, g, grads, True)
    assert g is not None
    g_s, g_a = g[..., : width], g[..., width:]
    if grads is not None:
        _backward(ts, spec.state, g_s, grads, False)
        _backward(ta, spec.action, g_a, grads, False)
        return None
    g_a = _backward(ta, spec.action, g_a, None, True)
    assert g_a is not None
    return g_a.float() / spec.action_scale


def critic_grads(spec: CriticSpec, pc: Sequence[Tensor], obs: Tensor, action: Tensor,
                 q_target: Tensor, dt: torch.dtype = torch.float32
                 ) -> tuple[list[Tensor], Tensor]:
    """∇ of Eq. 7, (1/B) Σ (Q(s_i, a_i) − y_i)², with respect to every member's critic
    weights ``pc`` (stacked, ``(K, ...)``), and the ``(K,)`` losses. ``q_target`` is y
    ``(K, B)`` (Eq. 6)."""
    q, t, tapes = _critic_forward(spec, pc, obs, action, dt)
    d = q - q_target
    losses = d.pow(2).mean(-1)
    grads: list[Tensor] = [None] * spec.n_params  # type: ignore[list-item]
    _critic_backward(spec, tapes, t, d * (2.0 / d.shape[-1]), dt, grads)
    return grads, losses


def twin_critic_grads(specs: tuple[CriticSpec, CriticSpec], pc: Sequence[Tensor],
                      obs: Tensor, action: Tensor, q_target: Tensor, scale: float = 1.0,
                      dt: torch.dtype = torch.float32) -> tuple[list[Tensor], Tensor]:
    """∇ of the twin critics' loss, ``scale`` · [(1/B) Σ (Q₁ − y)² + (1/B) Σ (Q₂ − y)²]
    (TD3's :func:`~egac.algos.td3.compute_loss_q`: ``scale`` 1; SAC's
    :func:`~egac.algos.sac.compute_loss_q`: 0.5), with respect to every member's weights
    of both critics ``pc`` (a :class:`~egac.nets.TwinCritic`'s list, ``specs`` where each
    critic's layers are in it), and the ``(K,)`` losses, each computed as the solo loss
    is. Each critic's gradient is the one :func:`critic_grads` forms for it, from
    ∂L/∂Qᵢ = 2·scale·(Qᵢ − y)/B, autograd's bits for these losses."""
    grads: list[Tensor] = [None] * specs[0].n_params  # type: ignore[list-item]
    means = []
    for spec in specs:
        q, t, tapes = _critic_forward(spec, pc, obs, action, dt)
        d = q - q_target
        means.append(d.pow(2).mean(-1))
        _critic_backward(spec, tapes, t, d * (2.0 * scale / d.shape[-1]), dt, grads)
    losses = means[0] + means[1]
    return grads, (losses if scale == 1.0 else scale * losses)


def actor_grads(actor: ActorSpec, critic: CriticSpec, pa: Sequence[Tensor],
                pc: Sequence[Tensor], obs: Tensor,
                transform: Callable[[Tensor], Tensor] | None = None,
                dt: torch.dtype = torch.float32) -> tuple[list[Tensor], Tensor]:
    """∇ of Eq. 8-9, −(1/B) Σ Q(s_i, a_i) with a_i = μ(s_i) (or ``transform(μ(s_i))``, the
    Eg-ac blend, differentiated with :func:`torch.func.vjp`), with respect to every
    member's actor weights ``pa``; the critic ``pc`` is held. Returns the gradients and the
    ``(K,)`` losses."""
    tape: Tape = []
    h = _forward(pa, actor.trunk, (obs / actor.obs_scale).to(dt), dt, tape)
    z = _forward(pa, [actor.head], h, dt, tape, relu=False).float()
    t = torch.tanh(z)
    mu = actor.bound * t
    if transform is None:
        a, pullback = mu, None
    else:
        a, pullback = torch.func.vjp(transform, mu)
    q, tq, tapes = _critic_forward(critic, pc, obs, a, dt)
    losses = -q.mean(-1)
    g_q = torch.full_like(q, -1.0 / q.shape[-1])
    g_a = _critic_backward(critic, tapes, tq, g_q, dt, None)
    assert g_a is not None
    g_mu = g_a if pullback is None else pullback(g_a)[0]
    g_z = torch.ops.aten.tanh_backward(g_mu * actor.bound, t)  # d[b tanh(z)]/dz
    grads: list[Tensor] = [None] * actor.n_params  # type: ignore[list-item]
    n = len(actor.trunk)
    g = _backward(tape[n:], [actor.head], g_z.to(dt), grads, True)
    _backward(tape[:n], actor.trunk, g, grads, False)
    return grads, losses


@dataclass(frozen=True)
class GaussianActorSpec:
    """Where a :class:`~egac.nets.SquashedGaussianActor` 's layers are in its parameter
    list, and its scales and bounds."""

    trunk: list[int]
    mean: int
    log_std: int
    obs_scale: float
    bound: float
    log_std_bounds: tuple[float, float]
    n_params: int

    @classmethod
    def of(cls, actor: nn.Module, names: Sequence[str]) -> GaussianActorSpec:
        if not isinstance(actor, SquashedGaussianActor):
            raise TypeError("hand-written backward: a SquashedGaussianActor, got "
                            f"{type(actor).__name__}")
        return cls(_linear_indices(actor.trunk, "trunk", names),
                   _linear_indices(actor.mean, "mean", names)[0],
                   _linear_indices(actor.log_std, "log_std", names)[0], actor.obs_scale,
                   actor.action_bound, (actor.log_std_min, actor.log_std_max), len(names))


def gaussian_policy(spec: GaussianActorSpec, pa: Sequence[Tensor], obs: Tensor, eps: Tensor,
                    dt: torch.dtype = torch.float32
                    ) -> tuple[tuple[Tensor, Tensor], Callable[[tuple[Tensor, Tensor]],
                                                                tuple[list[Tensor]]]]:
    """Every member's reparameterised sample of π(s) and its log-density, as
    :meth:`egac.nets.SquashedGaussianActor.forward` computes them from the standard-normal
    draw ``eps`` ``(K, B, act_dim)``, and the pullback of their cotangents to the actor's
    weight gradients: ``((action, log_prob), pullback)`` as :func:`torch.func.vjp` returns
    them for the stacked actor, ``pullback((g_action, g_log_prob)) -> (grads,)``.

    The trunk and both heads run in ``dt``; from the heads' float32 outputs on (log σ's
    squash, u = m + σε, tanh, the log-density) everything is float32, so in bf16 the values
    and gradients are autocast's to bf16 rounding (autocast runs those in bfloat16). With
    t = tanh(u): ∂a/∂u = b (1 − t²); ∂log π/∂u = 2t (the derivative of
    −log(1 − tanh² u)), ∂log π/∂log σ = −1 directly, and u carries ∂/∂m and σε ∂/∂log σ;
    log σ = lo + ½(hi − lo)(tanh x + 1) gives ∂/∂x through ``tanh_backward``.
    """
    lo, hi = spec.log_std_bounds
    tape: Tape = []
    h = _forward(pa, spec.trunk, (obs / spec.obs_scale).to(dt), dt, tape)
    head_m: Tape = []
    head_s: Tape = []
    mean = _forward(pa, [spec.mean], h, dt, head_m, relu=False).float()
    tx = torch.tanh(_forward(pa, [spec.log_std], h, dt, head_s, relu=False).float())
    log_std = lo + 0.5 * (hi - lo) * (tx + 1.0)
    sigma_eps = log_std.exp() * eps
    u = mean + sigma_eps
    t = torch.tanh(u)
    log_normal = -0.5 * eps.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)
    log_dtanh = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    log_prob = (log_normal - log_dtanh - math.log(spec.bound)).sum(-1)
    action = spec.bound * t

    def pullback(cotangents: tuple[Tensor, Tensor]) -> tuple[list[Tensor]]:
        g_action, g_log_prob = cotangents
        g_lp = g_log_prob.unsqueeze(-1)
        g_u = torch.ops.aten.tanh_backward(g_action * spec.bound, t) + g_lp * (2.0 * t)
        g_log_std = g_u * sigma_eps - g_lp
        g_x = torch.ops.aten.tanh_backward(g_log_std * (0.5 * (hi - lo)), tx)
        grads: list[Tensor] = [None] * spec.n_params  # type: ignore[list-item]
        g_h = _backward(head_m, [spec.mean], g_u.to(dt), grads, True)
        g_h2 = _backward(head_s, [spec.log_std], g_x.to(dt), grads, True)
        assert g_h is not None and g_h2 is not None
        _backward(tape, spec.trunk, g_h + g_h2, grads, False)
        return (grads,)

    return (action, log_prob), pullback
