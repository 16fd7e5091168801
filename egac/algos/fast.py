"""The compiled fast path shared by the learners: a whole update as one ``torch.compile`` graph.

A learner's eager update runs autograd's ``backward()`` and ``torch.optim.Adam.step()``: a
few hundred small kernels and Python calls per update, which on a CPU cost more than the
matrix products themselves (benchmarks/RESULTS.md). The fast path writes the same update
as a pure function of tensors — gradients with :func:`torch.func.grad_and_value` over
:func:`torch.func.functional_call`, Adam's step written out on the optimiser's own state
tensors, the Polyak step as one ``_foreach_lerp_`` — and compiles it whole
(``fullgraph=True``), so that inductor fuses the element-wise work around the products.

What stays the same (tests/test_fast.py):

- the arithmetic: the same losses (the learners' ``compute_*`` functions), the same Adam
  (:func:`adam_step` is ``torch.optim.Adam``'s single-tensor step, bias corrections in
  float64 as its Python floats are), the same random draws (noise is drawn outside the
  graph from the same generators in the same order; dropout inside it with
  ``fallback_random``, i.e. from the global RNG as eager does). Compiled kernels reorder
  floating-point sums, so results agree to rounding (about 1e-7 per update), not bit for bit;
- the state: parameters, ``torch.optim.Adam`` state and generators are updated in place,
  so checkpoints, resuming and the eager path see one state;
- a failure to compile is not a failed run: :class:`CompiledStep` warns once, names the
  error and runs the eager update from then on. With ``fullgraph=True`` a graph that cannot
  be captured fails before any of it runs, so no half-done update is left behind.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

log = logging.getLogger(__name__)

COMPILE_OPTIONS = {"fallback_random": True}
"""Inductor options: random ops (dropout) through aten, drawing what eager mode draws."""


class AdamView:
    """The tensors of a ``torch.optim.Adam`` that :func:`adam_step` updates in place.

    Creates the optimiser's per-parameter state as its first ``step()`` would (``step``
    0, zero moments), so an optimiser stepped only by the compiled path saves and loads as
    usual. Build a new view after ``optimizer.load_state_dict`` (it replaces the tensors).
    """

    def __init__(self, opt: torch.optim.Adam):
        if len(opt.param_groups) != 1:
            raise ValueError("AdamView: one parameter group expected")
        group = opt.param_groups[0]
        unsupported = [k for k in ("amsgrad", "maximize") if group.get(k)]
        if group.get("weight_decay", 0.0) != 0.0:
            unsupported.append("weight_decay")
        if unsupported:
            raise ValueError(f"AdamView: Adam options {unsupported} are not written out")
        self.lr = float(group["lr"])
        self.beta1, self.beta2 = (float(b) for b in group["betas"])
        self.eps = float(group["eps"])
        self.params: list[Tensor] = list(group["params"])
        self.exp_avg: list[Tensor] = []
        self.exp_avg_sq: list[Tensor] = []
        self.steps: list[Tensor] = []
        for p in self.params:
            st = opt.state[p]
            if not st:
                capturable = bool(group.get("capturable")) or bool(group.get("fused"))
                st["step"] = torch.zeros((), dtype=torch.float32,
                                         device=p.device if capturable else "cpu")
                st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            self.exp_avg.append(st["exp_avg"])
            self.exp_avg_sq.append(st["exp_avg_sq"])
            self.steps.append(st["step"])

    def tensors(self) -> tuple[list[Tensor], list[Tensor], list[Tensor], list[Tensor]]:
        return self.params, self.exp_avg, self.exp_avg_sq, self.steps


@torch.no_grad()
def adam_step(view: AdamView, state: tuple[list[Tensor], ...], grads: list[Tensor]) -> None:
    """``torch.optim.Adam``'s single-tensor step (no weight decay, no amsgrad), in place.

    m ← β₁m + (1 − β₁)g; v ← β₂v + (1 − β₂)g²;
    θ ← θ − lr/(1 − β₁ᵗ) · m / (√v / √(1 − β₂ᵗ) + ε).
    ``state`` is ``view.tensors()``, passed in so that a compiled caller sees them as inputs.
    """
    params, exp_avg, exp_avg_sq, steps = state
    b1, b2 = view.beta1, view.beta2
    # Indexing, not zip(..., strict=True): dynamo traced the latter wrongly (torch 2.13).
    for i, p in enumerate(params):
        g, m, v, t = grads[i], exp_avg[i], exp_avg_sq[i], steps[i]
        t.add_(1)
        m.lerp_(g, 1.0 - b1)
        v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
        t64 = t.to(device=p.device, dtype=torch.float64)
        step_size = (view.lr / (1.0 - b1 ** t64)).to(p.dtype)
        bc2_sqrt = (1.0 - b2 ** t64).sqrt().to(p.dtype)
        p.sub_(step_size * (m / (v.sqrt() / bc2_sqrt).add_(view.eps)))


def detached(names: list[str], params: list[Tensor]) -> dict[str, Tensor]:
    """``{name: parameter.detach()}``, the parameters :func:`torch.func.functional_call`
    differentiates with respect to (``names`` from ``named_parameters()``, same order)."""
    return {n: params[i].detach() for i, n in enumerate(names)}


class CompiledStep:
    """``fn`` compiled whole, with the eager ``fallback`` if compiling fails.

    Args:
        fn: the pure update step (tensors in, tensors out; mutates state in place).
        fallback: the learner's eager update, called with the same arguments.
        name: for messages, e.g. ``"DDPG update"``.

    ``compile_seconds`` is the wall time of the first call (tracing, compiling and one
    step); ``compiled`` says whether the compiled graph is in use.
    """

    RECOMPILE_LIMIT = 64
    """Graphs per code object before dynamo gives up (its default is 8). All learners of a
    class share one code object and each batch shape, network shape and Eg-ac phase is a
    graph of its own, so a notebook or test session comparing configurations needs more;
    with ``fullgraph=True`` the limit would otherwise fail the compile (and fall back)."""

    def __init__(self, fn: Callable[..., Any], fallback: Callable[..., Any], name: str):
        dynamo = torch._dynamo.config
        dynamo.recompile_limit = max(dynamo.recompile_limit, self.RECOMPILE_LIMIT)
        # dynamic=False: one graph per batch shape. The code object is shared by every
        # learner of a class, and a second batch size would otherwise turn on dynamic
        # shapes, which dropout does not support (torch 2.13).
        self._compiled = torch.compile(fn, fullgraph=True, dynamic=False,
                                       options=dict(COMPILE_OPTIONS))
        self._fallback = fallback
        self.name = name
        self.compiled = True
        self.compile_seconds: float | None = None

    def __call__(self, *args: Any) -> Any:
        if not self.compiled:
            return self._fallback(*args)
        first = self.compile_seconds is None
        t0 = time.perf_counter()
        try:
            # Every call is guarded, not only the first: a later call may compile a new
            # graph (Eg-ac past its cutoff, another batch shape) and fail there.
            out = self._compiled(*args)
        except Exception as err:  # any compiler failure falls back to eager
            self.compiled = False
            log.warning("%s: torch.compile failed (%s: %s); running the eager update "
                        "instead (set algo.compile=false to skip compiling)",
                        self.name, type(err).__name__, str(err).splitlines()[0][:300])
            log.debug("%s: the compile error", self.name, exc_info=True)
            return self._fallback(*args)
        if first:
            self.compile_seconds = time.perf_counter() - t0
        return out


def mode(module: torch.nn.Module, train: bool) -> None:
    """``module.train(train)`` only when it changes something (it walks every submodule)."""
    if module.training != train:
        module.train(train)
