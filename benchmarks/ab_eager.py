"""The eager paths against what they replaced, in one process, alternating (ABBA).

Four eager CPU paths do the old arithmetic with less dispatch, bit for bit:

- ``physics``: :func:`egac.sim.dynamics.physics_substeps` on numpy arrays up to
  ``NUMPY_MAX_ENVS`` envs (``tests/test_dynamics.py``) against the tensor loop; one
  :class:`~egac.sim.env.ARAEnv` step per ``--num-envs``, random actions (a pool of 8
  batches made before timing), ``check_finite`` off;
- ``update``: the eager update's gradients by plain autograd
  (:func:`egac.algos.functional.grads_and_value`, ``vjp_of``) against ``torch.func``'s
  ``grad_and_value`` / ``vjp`` (``tests/test_functional.py``); one ``algo.compile=false``
  update per ``--algos`` × ``--widths`` (hidden width of every layer), batch 100;
- ``single``: a solo run's one env, :class:`~egac.sim.scalar.SingleARAEnv` (the step on
  float32 scalars, ``tests/test_single_env.py``) against ``ARAEnv`` with ``num_envs = 1``;
- ``call``: the eager update's network calls by :func:`egac.algos.functional.functional_call`
  and Adam's step as ``_foreach`` ops, against ``torch.func.functional_call`` and Adam's
  per-tensor loop (``tests/test_functional.py``); updates as for ``update``.

Each side is timed in chunks that alternate chunk by chunk (ABBA), so that a machine whose
speed drifts (this shared host: 2× within minutes) slows both alike; the table gives the
median ms of each side and their ratio. One thread unless ``--threads``.

    python benchmarks/ab_eager.py [--parts physics,update,single,call] \
        [--num-envs 1,8,64,1024,4096,16384] [--algos ddpg,td3,sac,egac] [--widths 64,256] \
        [--rounds 12] [--json benchmarks/results_eager_paths.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shlex
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.func import grad_and_value, vjp

from egac import provenance
from egac.algos import base, functional, sac, td3
from egac.buffer import Batch
from egac.compose import compose_config
from egac.config import make_learner
from egac.sim import dynamics
from egac.sim.config import EnvConfig
from egac.sim.env import ARAEnv
from egac.sim.scalar import SingleARAEnv

OBS, ACT = 9, 3


def abba(sides: dict[str, Callable[[], Any]], run: Callable[[], None], rounds: int,
         reps: int) -> dict[str, list[float]]:
    """ms per ``run()`` under each side's context (``sides[name]()``), ``reps`` calls per
    chunk, the sides' chunks in ABBA order over ``rounds`` rounds."""
    names = list(sides)
    times: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            with sides[name]():
                for _ in range(2):  # untimed: the first calls after a switch
                    run()
                t0 = time.perf_counter()
                for _ in range(reps):
                    run()
                times[name].append(1e3 * (time.perf_counter() - t0) / reps)
    return times


@contextlib.contextmanager
def physics_limit(limit: int) -> Iterator[None]:
    old = dynamics.NUMPY_MAX_ENVS
    dynamics.NUMPY_MAX_ENVS = limit
    try:
        yield
    finally:
        dynamics.NUMPY_MAX_ENVS = old


def _torch_func_grads(fn: Any, *args: Any, argnums: Any = 0) -> Any:
    return grad_and_value(fn, argnums=argnums)(*args)


@contextlib.contextmanager
def torch_func_gradients() -> Iterator[None]:
    """The eager update as it was: ``torch.func.grad_and_value`` and ``vjp`` throughout."""
    saved = (base.grads_and_value, sac.grads_and_value, sac.vjp_of)
    base.grads_and_value = sac.grads_and_value = _torch_func_grads
    sac.vjp_of = vjp
    try:
        yield
    finally:
        base.grads_and_value, sac.grads_and_value, sac.vjp_of = saved


def _torch_func_call(module: Any, params: Any, args: Any, kwargs: Any = None) -> Any:
    return torch.func.functional_call(module, params, args if isinstance(args, tuple)
                                      else (args,), kwargs)


@contextlib.contextmanager
def torch_func_calls() -> Iterator[None]:
    """The eager update's network calls and Adam as they were: ``torch.func.functional_call``
    and the per-tensor loop."""
    saved = (base.functional_call, sac.functional_call, td3.functional_call,
             functional._foreach_applies)
    base.functional_call = sac.functional_call = td3.functional_call = _torch_func_call
    functional._foreach_applies = lambda params: False
    try:
        yield
    finally:
        (base.functional_call, sac.functional_call, td3.functional_call,
         functional._foreach_applies) = saved


def _record(part: str, key: dict, new: str, old: str, times: dict[str, list[float]]) -> dict:
    ms = {side: statistics.median(v) for side, v in times.items()}
    return {"part": part, **key, "new": new, "old": old, "new_ms": ms[new], "old_ms": ms[old],
            "speedup": ms[old] / ms[new], "new_ms_all": times[new], "old_ms_all": times[old]}


def measure_physics(n: int, rounds: int, step_budget: int, substeps: int) -> dict:
    """One env step at ``n`` envs: numpy physics against the tensor loop."""
    env = ARAEnv(EnvConfig(num_envs=n, substeps=substeps), seed=0)
    env.reset(seed=0)
    env.check_finite = False  # its host sync would be timed too
    pool = torch.from_numpy(np.random.default_rng(0).uniform(
        -0.05, 0.05, (8, n, 3)).astype(np.float32))
    turn = iter(range(10**12))

    def step() -> None:
        env.step(pool[next(turn) % 8])
    reps = max(5, min(40, step_budget // n))
    times = abba({"numpy": lambda: physics_limit(10**9), "tensor": lambda: physics_limit(0)},
                 step, rounds, reps)
    rec = _record("physics", {"num_envs": n}, "numpy", "tensor", times)
    rec["on_numpy_by_default"] = n <= dynamics.NUMPY_MAX_ENVS
    return rec


def measure_single(rounds: int, reps: int, substeps: int) -> dict:
    """One step of a solo run's one env: on scalars against ``ARAEnv``."""
    cfg = EnvConfig(num_envs=1, substeps=substeps)
    envs = {"scalar": SingleARAEnv(cfg, seed=0), "ARAEnv": ARAEnv(cfg, seed=0)}
    for env in envs.values():
        env.check_finite = False  # as the trainer steps it
    pool = torch.from_numpy(np.random.default_rng(0).uniform(
        -0.05, 0.05, (8, 1, 3)).astype(np.float32))
    turn = iter(range(10**12))
    current: list[Any] = [None]

    @contextlib.contextmanager
    def using(name: str) -> Iterator[None]:
        current[0] = envs[name]
        yield

    def step() -> None:
        current[0].step(pool[next(turn) % 8])
    times = abba({name: (lambda name=name: using(name)) for name in envs}, step, rounds, reps)
    return _record("single", {"num_envs": 1}, "scalar", "ARAEnv", times)


def measure_update(algo: str, width: int, rounds: int, reps: int, part: str = "update"
                   ) -> dict:
    """One eager update of ``algo`` with every hidden layer ``width`` wide: plain autograd
    against ``torch.func`` (``part="update"``), or the direct network calls and ``_foreach``
    Adam against ``torch.func.functional_call`` and the per-tensor loop (``"call"``)."""
    h = f"[{width},{width}]"
    cfg = compose_config([f"+algo={algo}", "algo.compile=false",
                          f"algo.actor_hidden=[{width},{width},{width}]",
                          f"algo.critic_state_hidden={h}", f"algo.critic_action_hidden={h}",
                          f"algo.critic_joint_hidden=[{width}]"])
    learner = make_learner(cfg.algo, OBS, ACT, cfg.env.action_bound, torch.device("cpu"), 0)
    g = torch.Generator().manual_seed(0)
    b = cfg.algo.batch_size
    obs = 0.1 * torch.randn(b, OBS, generator=g)
    batch = Batch(obs, 0.05 * torch.rand(b, ACT, generator=g), -torch.rand(b, generator=g),
                  obs + 0.01 * torch.randn(b, OBS, generator=g),
                  (torch.rand(b, generator=g) < 0.05).float())
    step = 10**6 if algo == "egac" else 0  # Eg-ac past its cutoff: DDPG's update

    def update() -> None:
        learner.update(batch, step)
    if part == "call":
        times = abba({"direct": contextlib.nullcontext, "torch.func": torch_func_calls},
                     update, rounds, reps)
        return _record("call", {"algo": algo, "width": width}, "direct", "torch.func", times)
    times = abba({"autograd": contextlib.nullcontext, "torch.func": torch_func_gradients},
                 update, rounds, reps)
    return _record("update", {"algo": algo, "width": width}, "autograd", "torch.func", times)


def _names(text: str) -> list[str]:
    return [x for x in text.split(",") if x]


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--parts", type=_names, default=["physics", "update", "single", "call"])
    p.add_argument("--num-envs", default="1,8,64,1024,4096,16384",
                   type=lambda s: [int(x) for x in _names(s)])
    p.add_argument("--algos", type=_names, default=["ddpg", "td3", "sac", "egac"])
    p.add_argument("--widths", default="64,256", type=lambda s: [int(x) for x in _names(s)])
    p.add_argument("--rounds", type=int, default=12, help="chunks per side (ABBA order)")
    p.add_argument("--step-budget", type=int, default=40_000,
                   help="env-steps per physics chunk: clip(budget / num_envs, 5, 40) steps")
    p.add_argument("--updates", type=int, default=10, help="updates per update chunk")
    p.add_argument("--substeps", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    records = []
    print(f"{'part':<8} {'config':<14} {'new':<9} {'ms':>8} {'old':<10} {'ms':>8} {'old/new':>8}")
    unknown = set(args.parts) - {"physics", "update", "single", "call"}
    if unknown:
        p.error(f"--parts: unknown {sorted(unknown)}; choose from physics, update, single, call")
    jobs = ([("physics", n) for n in args.num_envs] if "physics" in args.parts else []) + (
        [("update", (a, w)) for a in args.algos for w in args.widths]
        if "update" in args.parts else []) + (
        [("single", None)] if "single" in args.parts else []) + (
        [("call", (a, w)) for a in args.algos for w in args.widths]
        if "call" in args.parts else [])
    for part, what in jobs:
        if part == "physics":
            rec = measure_physics(what, args.rounds, args.step_budget, args.substeps)
            config = f"num_envs={what}"
        elif part == "single":
            rec = measure_single(args.rounds, max(5, min(40, args.step_budget)), args.substeps)
            config = "num_envs=1"
        else:
            rec = measure_update(*what, args.rounds, args.updates, part)
            config = f"{what[0]} w={what[1]}"
        records.append(rec)
        print(f"{part:<8} {config:<14} {rec['new']:<9} {rec['new_ms']:>8.3f} {rec['old']:<10} "
              f"{rec['old_ms']:>8.3f} {rec['speedup']:>7.2f}x", flush=True)
    print(f"\n{provenance.machine_summary()}, {args.threads} thread(s), physics substeps "
          f"{args.substeps}, NUMPY_MAX_ENVS {dynamics.NUMPY_MAX_ENVS}")
    if args.json:
        out = {"command": "python benchmarks/ab_eager.py " + shlex.join(argv or []),
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "machine": provenance.machine_summary(), "threads": args.threads,
               "numpy_max_envs": dynamics.NUMPY_MAX_ENVS, "records": records}
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return records


if __name__ == "__main__":
    import sys
    main(sys.argv[1:])
