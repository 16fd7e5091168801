"""The eager CPU env step with its physics on numpy arrays against the tensor loop.

:func:`egac.sim.dynamics.physics_substeps` runs its sub-steps on numpy arrays up to
``NUMPY_MAX_ENVS`` envs (eager, CPU; bit for bit the tensor loop, ``tests/test_dynamics.py``)
and on tensors past it. This script times one :class:`~egac.sim.env.ARAEnv` step both
ways in one process, the two paths alternating chunk by chunk (ABBA), so that a machine
whose speed drifts (a shared host) slows both alike; per ``num_envs`` it reports the
median ms per env step of each path and their ratio. Actions are random (a pool of 8
batches made before timing), ``check_finite`` off, one thread unless ``--threads``.

    python benchmarks/ab_physics.py [--num-envs 1,8,64,1024,4096,16384] [--rounds 12] \
        [--json benchmarks/results_physics_numpy.json]
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from egac import provenance
from egac.sim import dynamics
from egac.sim.config import EnvConfig
from egac.sim.env import ARAEnv

PATHS = ("numpy", "tensor")


def measure(n: int, rounds: int, step_budget: int, substeps: int) -> dict:
    """Median ms per env step of each path at ``n`` envs (ABBA chunks of ``steps``)."""
    env = ARAEnv(EnvConfig(num_envs=n, substeps=substeps), seed=0)
    env.reset(seed=0)
    env.check_finite = False  # its host sync would be timed too
    pool = torch.from_numpy(np.random.default_rng(0).uniform(
        -0.05, 0.05, (8, n, 3)).astype(np.float32))
    steps = max(5, min(40, step_budget // n))
    times: dict[str, list[float]] = {p: [] for p in PATHS}
    limit = dynamics.NUMPY_MAX_ENVS
    try:
        for r in range(rounds):
            for path in PATHS if r % 2 == 0 else PATHS[::-1]:
                dynamics.NUMPY_MAX_ENVS = 10**9 if path == "numpy" else 0
                for i in range(2):  # untimed: the first step after a switch
                    env.step(pool[i % 8])
                t0 = time.perf_counter()
                for i in range(steps):
                    env.step(pool[i % 8])
                times[path].append(1e3 * (time.perf_counter() - t0) / steps)
    finally:
        dynamics.NUMPY_MAX_ENVS = limit
    ms = {p: statistics.median(v) for p, v in times.items()}
    return {"num_envs": n, "steps_per_chunk": steps, "rounds": rounds,
            "numpy_ms": ms["numpy"], "tensor_ms": ms["tensor"],
            "speedup": ms["tensor"] / ms["numpy"],
            "numpy_ms_all": times["numpy"], "tensor_ms_all": times["tensor"],
            "on_numpy_by_default": n <= limit}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", default="1,8,64,1024,4096,16384",
                   type=lambda s: [int(x) for x in s.split(",") if x])
    p.add_argument("--rounds", type=int, default=12, help="chunks per path (ABBA order)")
    p.add_argument("--step-budget", type=int, default=40_000,
                   help="env-steps per chunk: chunk = clip(budget / num_envs, 5, 40) steps")
    p.add_argument("--substeps", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"{'num_envs':>8} {'numpy ms':>9} {'tensor ms':>9} {'tensor/numpy':>12}  default")
    records = []
    for n in args.num_envs:
        rec = measure(n, args.rounds, args.step_budget, args.substeps)
        records.append(rec)
        print(f"{n:>8} {rec['numpy_ms']:>9.3f} {rec['tensor_ms']:>9.3f} "
              f"{rec['speedup']:>11.2f}x  {'numpy' if rec['on_numpy_by_default'] else 'tensor'}",
              flush=True)
    print(f"\n{provenance.machine_summary()}, {args.threads} thread(s), substeps "
          f"{args.substeps}, NUMPY_MAX_ENVS {dynamics.NUMPY_MAX_ENVS}")
    if args.json:
        out = {"command": "python benchmarks/ab_physics.py " + shlex.join(argv or []),
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "machine": provenance.machine_summary(), "threads": args.threads,
               "numpy_max_envs": dynamics.NUMPY_MAX_ENVS, "records": records}
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return records


if __name__ == "__main__":
    import sys
    main(sys.argv[1:])
