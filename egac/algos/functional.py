"""The update as a pure function of tensors, and the step that runs it compiled or not.

Every learner has exactly one update (``_update`` in its file): gradients with
:func:`torch.func.grad_and_value` (or ``vjp``) over :func:`torch.func.functional_call` of
its networks, Adam's step written out by :func:`adam_step` on the :class:`Adam` state's
tensors, the Polyak step as one ``_foreach_lerp_``. Written this way the update is

- compilable whole (``fullgraph=True``): inductor fuses the element-wise work around the
  matrix products — several times fewer kernels than autograd's ``backward()`` plus
  ``torch.optim.Adam.step()`` on a CPU, where those calls cost more than the products
  (benchmarks/RESULTS.md);
- the same arithmetic uncompiled (``algo.compile=false``, or when compiling fails), so
  there is no second update to keep in step with the first;
- a function of its parameters, which ``torch.func.vmap`` can map over stacked members.

What stays the same as ``backward()`` + ``torch.optim.Adam`` (tests/test_reference.py
compares with numbers recorded from that implementation, tests/test_functional.py with
``torch.optim.Adam`` itself): the losses (the learners' ``compute_*`` functions), Adam's
single-tensor algorithm with its float64 bias corrections, and the random draws (noise is
drawn outside the update from the learners' generators in a fixed order; dropout inside it,
with ``fallback_random`` when compiled, i.e. from the global RNG as eager mode draws it).
Compiled kernels reorder floating-point sums, so compiled and uncompiled agree to rounding
(about 1e-7 per update), not bit for bit.

Mixed precision (``algo.precision=bf16``, :func:`autocast` and :func:`in_precision`): the
networks' calls inside the update run under ``torch.autocast`` to bfloat16, so their matrix
products, forward and backward, run in bf16 (on CPUs with AMX several times the fp32 rate);
each network's outputs are cast back to float32 at its boundary, so the TD target, the
losses, the gradients of the float32 master weights, Adam's state and the Polyak step are
float32 arithmetic as in fp32. With ``fp32`` the update's code is exactly the fp32 code.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import torch
from torch import Tensor
from torch.func import grad_and_value, vjp
from torch.utils._pytree import tree_flatten, tree_map, tree_unflatten

from egac.sim.dynamics import in_graph_transform

log = logging.getLogger(__name__)

COMPILE_OPTIONS = {"fallback_random": True}
"""Inductor options: random ops (dropout) through aten, drawing what eager mode draws."""

PRECISIONS = ("fp32", "bf16")
"""Values of ``algo.precision``: the dtype of the update's matrix products."""

Fn = TypeVar("Fn", bound=Callable[..., Any])


@torch.library.custom_op("egac::realized", mutates_args=())
def realized(x: Tensor) -> Tensor:
    """``x``, as a tensor computed once: an identity that Inductor cannot see into.

    Inductor inlines a cheap-looking element-wise value into every loop that reads it, so
    Adam's bias corrections — a float64 ``pow`` of the step count, one number per member —
    were recomputed by ``std::pow`` for every vector of 16 parameters of every layer (a
    libm call the C++ compiler may not hoist out of the loop, since it may set ``errno``):
    an Eg-ac population of 16 spent ~17 ms of its ~104 ms bf16 update there
    (benchmarks/RESULTS.md, "The bias corrections computed once"). Passed through this op,
    the value is written once by the kernel that computes it — the same expression, so the
    same bits — and the loops load it. Uncompiled it is a copy.
    """
    return x.clone()


@realized.register_fake
def _(x: Tensor) -> Tensor:
    return torch.empty_like(x)


def bias_corrections(lr: float | Tensor, step: Tensor, betas: tuple[float, float],
                     dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """Adam's ``lr / (1 − β₁ᵗ)`` and ``√(1 − β₂ᵗ)`` for the step count(s) ``step`` (already
    counted; one, or ``(K,)`` with ``lr (K,)``), computed in float64 as Adam's Python floats
    are, cast to ``dtype`` and :func:`realized`, so a compiled update computes them once.
    Uncompiled they are copied instead, which is what :func:`realized` does there: a call of
    the custom op costs ~25 µs more than the copy, and the first one in a process imports
    ``torch._dynamo`` (~1 s) even where nothing is compiled."""
    b1, b2 = betas
    t64 = step.to(torch.float64)
    once = realized if torch.compiler.is_compiling() else Tensor.clone
    return (once((lr / (1.0 - b1 ** t64)).to(dtype)),
            once((1.0 - b2 ** t64).sqrt().to(dtype)))


def compute_dtype(precision: str) -> torch.dtype:
    """The dtype the matrix products of ``precision`` run in: bfloat16 for ``bf16``,
    float32 for ``fp32`` (parameters, optimiser state and losses stay float32 in both)."""
    return torch.bfloat16 if _checked(precision) == "bf16" else torch.float32


def autocast(precision: str, device: torch.device | str
             ) -> contextlib.AbstractContextManager[Any]:
    """The context in which a network call of the update computes in ``precision``.

    ``bf16``: ``torch.autocast`` to bfloat16 on ``device``'s type (cpu, cuda): matrix
    products (``linear``, ``addmm``, ``bmm`` ...) cast their inputs to bf16 and accumulate
    in float32, their backward runs in bf16, and gradients reach float32 leaves as float32.
    ``fp32``: a ``nullcontext``. Cast what the block returns to float32 before loss
    arithmetic (:func:`in_precision` does both).
    """
    if _checked(precision) == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type,
                          dtype=compute_dtype(precision))


def in_precision(fn: Fn, precision: str, device: torch.device | str) -> Fn:
    """``fn`` (a network call) under :func:`autocast`, its floating outputs cast to float32.

    ``fp32`` returns ``fn`` itself, so fp32 updates run the very code they ran before.
    """
    if _checked(precision) == "fp32":
        return fn

    def mixed(*args: Any, **kwargs: Any) -> Any:
        with autocast(precision, device):
            out = fn(*args, **kwargs)
        return tree_map(lambda x: x.float() if isinstance(x, Tensor) and x.is_floating_point()
                        else x, out)

    return mixed  # type: ignore[return-value]


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` multiplies bfloat16 matrices in hardware: a CPU with AMX tiles or
    AVX-512 BF16, a CUDA GPU of compute capability 8.0 or more (Ampere and later). Elsewhere
    (an AVX2-only CPU, say) bf16 products are emulated: 12-20× slower than float32 ones on
    a Zen 1 EPYC, ~60× on a Zen 3 (benchmarks/RESULTS.md)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_capability(device) >= (8, 0)
    if device.type != "cpu":
        return True  # mps, xpu ...: not ours to judge
    cpu = torch.cpu
    return bool(cpu._is_amx_tile_supported() or cpu._is_avx512_bf16_supported())


def precision_warning(precision: str, device: torch.device | str) -> str | None:
    """A warning for ``algo.precision=bf16`` on a device without bf16 matrix units (None
    where there is nothing to say): the run is correct there, only slower than fp32."""
    if _checked(precision) != "bf16" or native_bf16(device):
        return None
    where = torch.device(device)
    name = (torch.cuda.get_device_name(where) if where.type == "cuda"
            else f"this CPU ({torch.backends.cpu.get_cpu_capability()}, no AMX or "
                 "AVX-512 BF16)")
    return (f"algo.precision=bf16 on {name}: its bf16 matrix products are emulated, "
            "tens of times slower than float32 ones (12-60× on the AVX2 CPUs measured, "
            "benchmarks/RESULTS.md \"bf16 without bf16 hardware\"); the run is correct, only "
            "slow. Use algo.precision=fp32 here, bf16 on a CPU with AMX or AVX-512 BF16 or a "
            "GPU from Ampere on")


def _checked(precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"precision: must be one of {', '.join(PRECISIONS)}, "
                         f"got {precision!r}")
    return precision


class Adam:
    """The state of Adam (Kingma & Ba 2015) over a list of tensors, stepped by :func:`adam_step`.

    ``torch.optim.Adam``'s algorithm without weight decay or amsgrad; its state dict has
    ``torch.optim.Adam``'s format (``state[i]`` with ``step``, ``exp_avg``,
    ``exp_avg_sq``; one ``param_groups`` entry), so checkpoints read and written by a
    ``torch.optim.Adam`` load here and the other way round. All of a group's tensors take
    their steps together, so one step count serves them all (saved per tensor, as Adam does).
    """

    def __init__(self, params: Iterable[Tensor], lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.params = list(params)
        if not self.params:
            raise ValueError("Adam: no parameters")
        self.lr, self.eps = float(lr), float(eps)
        self.beta1, self.beta2 = float(betas[0]), float(betas[1])
        device = self.params[0].device
        self.step = torch.zeros((), dtype=torch.float32, device=device)
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format)
                        for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format)
                           for p in self.params]

    def tensors(self) -> tuple[list[Tensor], list[Tensor], list[Tensor], Tensor]:
        """``(params, exp_avg, exp_avg_sq, step)``: what a compiled update takes as inputs."""
        return self.params, self.exp_avg, self.exp_avg_sq, self.step

    def state_dict(self) -> dict[str, Any]:
        state = {i: {"step": self.step.detach().clone().cpu(), "exp_avg": m,
                     "exp_avg_sq": v}
                 for i, (m, v) in enumerate(zip(self.exp_avg, self.exp_avg_sq, strict=True))}
        group = {"lr": self.lr, "betas": (self.beta1, self.beta2), "eps": self.eps,
                 "weight_decay": 0.0, "amsgrad": False, "maximize": False,
                 "params": list(range(len(self.params)))}
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore moments and step in place (compiled updates keep their input tensors).

        An empty ``state`` (an optimiser that never stepped) restores the initial state.
        """
        state = sd["state"]
        groups = sd["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) != len(self.params):
            raise ValueError(f"Adam: state for {[len(g['params']) for g in groups]} tensors, "
                             f"this optimiser has {len(self.params)}")
        with torch.no_grad():
            if not state:
                self.step.zero_()
                for m, v in zip(self.exp_avg, self.exp_avg_sq, strict=True):
                    m.zero_()
                    v.zero_()
                return
            entries = [state[k] for k in groups[0]["params"]]
            self.step.copy_(torch.as_tensor(entries[0]["step"], dtype=torch.float32))
            for m, v, st in zip(self.exp_avg, self.exp_avg_sq, entries, strict=True):
                m.copy_(st["exp_avg"])
                v.copy_(st["exp_avg_sq"])


@torch.no_grad()
def adam_step(opt: Adam, state: tuple[list[Tensor], list[Tensor], list[Tensor], Tensor],
              grads: list[Tensor]) -> None:
    """One step of ``torch.optim.Adam``'s single-tensor algorithm, in place.

    m ← β₁m + (1 − β₁)g; v ← β₂v + (1 − β₂)g²;
    θ ← θ − lr/(1 − β₁ᵗ) · m / (√v / √(1 − β₂ᵗ) + ε).
    ``state`` is ``opt.tensors()``, passed in so that a compiled caller sees them as inputs.
    The bias corrections are computed in float64, as Adam's Python floats are.
    """
    params, exp_avg, exp_avg_sq, step = state
    b1, b2 = opt.beta1, opt.beta2
    step.add_(1)
    if _foreach_applies(params):
        # The same per-tensor ops in the same order, each looped over the tensors in C++
        # (on the CPU torch's _foreach ops run the single-tensor kernels), so the same bits
        # without ~8 Python calls per parameter tensor.
        step_size, bc2_sqrt = bias_corrections(opt.lr, step, (b1, b2), params[0].dtype)
        torch._foreach_lerp_(exp_avg, grads, 1.0 - b1)
        torch._foreach_mul_(exp_avg_sq, b2)
        torch._foreach_addcmul_(exp_avg_sq, grads, grads, value=1.0 - b2)
        denom = torch._foreach_sqrt(exp_avg_sq)
        torch._foreach_div_(denom, bc2_sqrt)
        torch._foreach_add_(denom, opt.eps)
        update = torch._foreach_div(exp_avg, denom)
        torch._foreach_mul_(update, step_size)  # step_size · (m / d) as x · y = y · x
        torch._foreach_sub_(params, update)
        return
    # Once per dtype, not inside each loop (bias_corrections).
    corrections: dict[torch.dtype, tuple[Tensor, Tensor]] = {}
    # Indexing, not zip(..., strict=True): dynamo traced the latter wrongly (torch 2.13).
    for i, p in enumerate(params):
        g, m, v = grads[i], exp_avg[i], exp_avg_sq[i]
        m.lerp_(g, 1.0 - b1)
        v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
        if p.dtype not in corrections:
            corrections[p.dtype] = bias_corrections(opt.lr, step, (b1, b2), p.dtype)
        step_size, bc2_sqrt = corrections[p.dtype]
        p.sub_(step_size * (m / (v.sqrt() / bc2_sqrt).add_(opt.eps)))


def _foreach_applies(params: list[Tensor]) -> bool:
    """Whether :func:`adam_step` may take its ``_foreach`` form: eager (:func:`_traced`
    keeps compiled graphs as they were), every tensor float32 (or every one float64) on the
    CPU — where the _foreach ops are loops over the single-tensor kernels (CUDA's fused
    ones may round differently; in float16/bfloat16 ``_foreach_mul_`` by a scalar rounds
    differently from ``mul_``)."""
    return (bool(params) and not _traced() and params[0].device.type == "cpu"
            and params[0].dtype in (torch.float32, torch.float64)
            and all(p.dtype == params[0].dtype and p.device.type == "cpu" for p in params))


def grads_and_value(fn: Callable[..., Tensor], *args: Any, argnums: int | tuple[int, ...] = 0
                    ) -> tuple[Any, Tensor]:
    """``torch.func.grad_and_value(fn, argnums)(*args)``: the gradient of the scalar
    ``fn(*args)`` with respect to the ``argnums`` arguments (tensors or pytrees of them;
    zeros where it does not depend on one) and its value, detached.

    Under ``torch.compile`` it is ``grad_and_value`` itself, the form the compiler captures
    whole (and so inside a ``torch.func`` transform). Eager it is plain autograd on leaf
    copies of those arguments: the same backward formulas through the same engine, so the
    same bits (tests/test_functional.py), without ``torch.func``'s wrapper around every
    tensor of the loss: an eager update 1.1-1.4× as fast (benchmarks/ab_eager.py;
    RESULTS.md "Eager paths without the dispatch overhead").
    """
    if _traced():
        return grad_and_value(fn, argnums=argnums)(*args)
    nums = tuple(i % len(args) for i in ((argnums,) if isinstance(argnums, int) else argnums))
    args = tuple(tree_map(_leaf, a) if i in nums else a for i, a in enumerate(args))
    wrt = [args[i] for i in nums]
    with torch.enable_grad():
        value = fn(*args)
        if value.numel() != 1:  # torch.func's rule
            raise RuntimeError(f"grads_and_value: fn must return a scalar tensor, got shape "
                               f"{tuple(value.shape)}")
        flat, spec = tree_flatten(wrt)
        grads = tree_unflatten(_grads([value], flat, None), spec)
    return (grads[0] if isinstance(argnums, int) else tuple(grads)), value.detach()


def functional_call(module: torch.nn.Module, params: dict[str, Tensor], args: Any,
                    kwargs: dict[str, Any] | None = None) -> Any:
    """``module(*args, **kwargs)`` with its parameters named in ``params`` replaced by those
    tensors: :func:`torch.func.functional_call`.

    Eager (not :func:`_traced`) the tensors go straight into the modules' ``_parameters``
    slots, as ``torch.func`` puts them there, and back after the call — the same forward on
    the same tensors, bit for bit, without ``torch.func``'s heavier per-call bookkeeping
    (~0.5 ms a call, about as much as a 64-wide critic's forward itself; the slots are
    found afresh on every call, ~50 µs, so a module changed since its last call is
    handled). Traced, it is ``torch.func.functional_call``, so compiled graphs and vmapped
    members do not change; so is it for a module with buffers or with tied parameters (one
    tensor under two names), whose semantics ``torch.func`` defines.
    """
    args = args if isinstance(args, tuple) else (args,)
    slots = None if _traced() else _slots(module)
    if slots is None:
        return torch.func.functional_call(module, params, args, kwargs)
    swaps = [(table, leaf, params[name]) for name, table, leaf in slots if name in params]
    saved = [(table, leaf, table[leaf]) for table, leaf, _ in swaps]
    try:
        for table, leaf, tensor in swaps:
            table[leaf] = tensor
        return module(*args, **(kwargs or {}))
    finally:
        for table, leaf, tensor in saved:
            table[leaf] = tensor


def _slots(module: torch.nn.Module) -> list[tuple[str, dict[str, Any], str]] | None:
    """``(name, the owning module's _parameters, leaf name)`` of every parameter of
    ``module``; None where it has a buffer or one tensor has two names (tied)."""
    slots: list[tuple[str, dict[str, Any], str]] = []
    seen: set[int] = set()
    for prefix, sub in module.named_modules(remove_duplicate=False):
        if any(b is not None for b in sub._buffers.values()):
            return None
        table = sub._parameters
        for leaf, t in table.items():
            if t is None:
                continue
            if id(t) in seen:
                return None
            seen.add(id(t))
            slots.append((f"{prefix}.{leaf}" if prefix else leaf, table, leaf))
    return slots


def vjp_of(fn: Callable[..., Any], *primals: Any) -> tuple[Any, Callable[[Any], tuple]]:
    """``torch.func.vjp(fn, *primals)``: ``fn``'s outputs (detached) and the function that
    takes their cotangents to the primals'. Compiled as it is; eager by plain autograd, as
    :func:`grads_and_value` and for the same reason; eager, that function may be called
    once (autograd frees the graph), as the update does."""
    if _traced():
        return vjp(fn, *primals)
    primals = tuple(tree_map(_leaf, p) for p in primals)
    with torch.enable_grad():
        out = fn(*primals)
    flat_out, _ = tree_flatten(out)
    flat_in, spec = tree_flatten(list(primals))

    def pull(cotangents: Any) -> tuple:
        flat_ct, _ = tree_flatten(cotangents)
        return tuple(tree_unflatten(_grads(flat_out, flat_in, flat_ct), spec))

    return tree_map(lambda t: t.detach() if isinstance(t, Tensor) else t, out), pull


def _traced() -> bool:
    """Under ``torch.compile``, inside a ``torch.func`` transform (``vmap`` over stacked
    members, say) or under ``torch.inference_mode`` (which records no graph): where plain
    autograd cannot stand in for ``torch.func``."""
    return in_graph_transform() or torch.is_inference_mode_enabled()


def _grads(outputs: list[Tensor], inputs: list[Tensor], cotangents: list[Tensor] | None
           ) -> list[Tensor]:
    """∂(outputs · cotangents)/∂inputs by autograd, zeros for inputs nothing depends on
    (as ``torch.func`` gives them), also where no output depends on any input."""
    pairs = [(o, None if cotangents is None else cotangents[i])
             for i, o in enumerate(outputs) if o.requires_grad]
    if not pairs:
        return [torch.zeros_like(t) for t in inputs]
    outs, cts = zip(*pairs, strict=True)
    return list(torch.autograd.grad(outs, inputs, None if cotangents is None else cts,
                                    allow_unused=True, materialize_grads=True))


def _leaf(t: Any) -> Any:
    return t.detach().requires_grad_() if isinstance(t, Tensor) else t


def detached(names: list[str], params: list[Tensor]) -> dict[str, Tensor]:
    """``{name: parameter.detach()}``, the parameters :func:`torch.func.functional_call`
    differentiates with respect to (``names`` from ``named_parameters()``, same order)."""
    return {n: params[i].detach() for i, n in enumerate(names)}


class Step:
    """A learner's update ``fn``, compiled whole when ``compile`` is set, else run as is.

    Args:
        fn: the pure update (tensors and Python constants in, tensors out; mutates the
            parameters and optimiser state in place).
        name: for messages, e.g. ``"DDPG update"``.
        compile: compile ``fn`` with ``torch.compile(fullgraph=True)``. If compiling
            fails — on the first call or a later graph (Eg-ac's second at its cutoff,
            another batch shape) — it warns once, naming the error, and runs ``fn``
            uncompiled from then on. With ``fullgraph=True`` a graph that cannot be
            captured fails before any of it runs, so no half-done update is left behind;
            an error raised while a compiled graph runs (out of memory) is raised as is.
        cuda_graphs: with ``compile``, replay the compiled graph as a CUDA graph (CUDA
            tensors only; the caller marks mutated non-parameter inputs static). Each call
            starts a new graph step and returns copies of the graph's outputs, which the
            next replay overwrites.

    ``compile_seconds`` is the wall time of the first compiled call (tracing, compiling and
    one step); ``compiled`` says whether the compiled graph is in use.
    """

    RECOMPILE_LIMIT = 64
    """Graphs per code object before dynamo gives up (its default is 8). All learners of a
    class share one code object and each batch shape, network shape and Eg-ac phase is a
    graph of its own, so a notebook or test session comparing configurations needs more;
    with ``fullgraph=True`` the limit would otherwise fail the compile (and fall back)."""

    def __init__(self, fn: Callable[..., Any], name: str, compile: bool = True,
                 cuda_graphs: bool = False) -> None:
        self._fn = fn
        self.name = name
        self.compiled = compile
        self.cuda_graphs = compile and cuda_graphs
        self.compile_seconds: float | None = None
        self._compiled: Callable[..., Any] | None = None
        if compile:
            dynamo = torch._dynamo.config
            dynamo.recompile_limit = max(dynamo.recompile_limit, self.RECOMPILE_LIMIT)
            # dynamic=False: one graph per batch shape. The code object is shared by every
            # learner of a class, and a second batch size would otherwise turn on dynamic
            # shapes, which dropout does not support (torch 2.13).
            options: dict[str, Any] = dict(COMPILE_OPTIONS)
            if cuda_graphs:
                options["triton.cudagraphs"] = True  # what mode="reduce-overhead" sets
            self._compiled = torch.compile(fn, fullgraph=True, dynamic=False, options=options)

    def __call__(self, *args: Any) -> Any:
        if not self.compiled or self._compiled is None:
            return self._fn(*args)
        first = self.compile_seconds is None
        t0 = time.perf_counter()
        try:
            # Every call is guarded, not only the first: a later call may compile a new
            # graph and fail there.
            if self.cuda_graphs:
                torch.compiler.cudagraph_mark_step_begin()
            out = self._compiled(*args)
            if self.cuda_graphs:
                out = tree_map(lambda x: x.clone() if isinstance(x, Tensor) else x, out)
        except Exception as err:
            if not _is_compile_error(err):
                # Raised while the compiled update ran (out of memory, say): parameters and
                # Adam state may be half-updated, so a re-run would apply a step twice.
                raise
            self.compiled = False
            log.warning("%s: torch.compile failed (%s: %s); running the update uncompiled "
                        "instead (set algo.compile=false to skip compiling)",
                        self.name, type(err).__name__, str(err).splitlines()[0][:300])
            log.debug("%s: the compile error", self.name, exc_info=True)
            return self._fn(*args)
        if first:
            self.compile_seconds = time.perf_counter() - t0
        return out


def _is_compile_error(err: BaseException) -> bool:
    """An error of tracing or compiling (dynamo, inductor), raised before the graph runs
    (``fullgraph=True``): safe to answer with the uncompiled update."""
    for e in (err, err.__cause__):
        if e is None:
            continue
        if isinstance(e, torch._dynamo.exc.TorchDynamoException):
            return True
        if type(e).__module__.startswith(("torch._dynamo", "torch._inductor")):
            return True
    return False


def mode(module: torch.nn.Module, train: bool) -> None:
    """``module.train(train)`` only when it changes something (it walks every submodule)."""
    if module.training != train:
        module.train(train)
