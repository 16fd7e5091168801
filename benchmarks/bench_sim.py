"""Throughput and memory of the batched ARA simulator.

Measures env-steps per second (``num_envs`` × batched steps / seconds) of
:class:`egac.sim.env.ARAEnv` stepped directly (backend ``native``), eager and
``torch.compile``d (``EnvConfig(compile=True)``), on CPU and CUDA, and of the same env
through gymnasium's ``SyncVectorEnv`` of the single-env adapter (backend ``gym_sync``,
eager) at the smaller sizes, for the ratio of one batched simulator to a Python loop of
single envs; and one step of the single gymnasium env an SB3 user trains on (backend
``gym_env``) with each ``ARAGymEnv`` backend (``gym_backend``: ``scalar``, the default
float32-scalar step, and ``batched``, the ``ARAEnv`` it replaces). Prints a table;
``--json`` / ``--csv`` write one record per configuration.

    python benchmarks/bench_sim.py                       # all sizes, eager, CPU (+ CUDA)
    python benchmarks/bench_sim.py --modes eager,compile --num-envs 1,1024 --json out.json

How it measures:

- Actions come from a pool of 8 random batches made before timing, cycled; nothing but
  ``env.step`` runs inside the timed loop.
- ``steps_per_s`` is ``num_envs`` / the median seconds per batched step over ``--repeats``
  equal chunks of the ``--steps`` timed steps (``_best`` / ``_worst``: the fastest and
  slowest chunk), since other processes on a shared machine come and go in bursts.
- ``env.check_finite = False`` everywhere: the NaN guard on actions costs a host sync per
  step, which would time the guard, not the simulator.
- The first step is timed on its own and left out of the steady state, followed by
  ``--warmup`` untimed steps. In ``compile`` mode the first step holds the compile;
  ``compile_s`` is the first and the warm-up steps less as many steady-state steps, so a
  recompile in the warm-up counts too.
- On CUDA the device is synchronised before the clock starts and before it stops.
- Peak memory (``peak_mem_mb``, its meaning in ``peak_mem_kind``):
  CUDA: ``torch.cuda.max_memory_allocated`` over env creation and all steps (the action
  pool, a few MB at most, included). CPU: the rise of the process's peak resident set
  (``resource.getrusage(RUSAGE_SELF).ru_maxrss``) from just before the env is created to
  the end; it holds the env, the step's temporaries, allocator slack and, in compile mode,
  the compiler's own memory. ``tracemalloc`` cannot see torch's allocations. The peak RSS
  never falls, so every configuration runs in a fresh interpreter by default
  (``--no-isolate`` runs them in this process: quicker, but then the CPU figure is only
  the rise over all earlier configurations). ``state_mb`` is the exact size of the env's
  state tensors (``ARAEnv.state_dict()``), a floor under either figure.

Timings on a shared machine are noisy: compare records of one run, and read ``threads``
and ``cpu_model`` before comparing runs. Where other busy processes share the cores, pass
``--threads 1``: torch's OpenMP workers spin at every parallel region's barrier for a thread
that the OS has descheduled, and on 2 shared cores that made a compiled 1024-env step take
120 ms with 2 threads against 0.8 ms with 1. Results are never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from egac import profiling, provenance

DEFAULT_NUM_ENVS = (1, 64, 1024, 16384, 65536)
SYNC_MAX_NUM_ENVS = 1024
ACTION_POOL = 8


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=_ints, default=list(DEFAULT_NUM_ENVS),
                   help="comma-separated batch sizes (default: %(default)s)")
    p.add_argument("--steps", type=int, default=50, help="timed batched steps per config")
    p.add_argument("--warmup", type=int, default=3, help="untimed steps after the first")
    p.add_argument("--repeats", type=int, default=5,
                   help="chunks the timed steps are split into; the median chunk is reported")
    p.add_argument("--modes", type=_names, default=["eager"],
                   help="comma-separated: eager, compile (default: eager)")
    p.add_argument("--devices", type=_names, default=None,
                   help="comma-separated: cpu, cuda (default: cpu, and cuda where present)")
    p.add_argument("--substeps", type=int, default=10, help="physics sub-steps per env step")
    p.add_argument("--sync-num-envs", type=_ints, default=None,
                   help=f"sizes for the SyncVectorEnv of single envs (default: the --num-envs "
                        f"up to {SYNC_MAX_NUM_ENVS}); empty string: none")
    p.add_argument("--sync-steps", type=int, default=None,
                   help="timed steps of the SyncVectorEnv runs (default: min(--steps, 10))")
    p.add_argument("--gym-env", action=argparse.BooleanOptionalAction, default=True,
                   help="also time one step of gymnasium.make('egac/ARA-v0'), the single "
                        "env an SB3 user trains on (default: on)")
    p.add_argument("--gym-backends", type=_names, default=["scalar", "batched"],
                   help="ARAGymEnv backends to time in the gym_env rows: scalar (the "
                        "default one a user gets), batched (default: both)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch.set_num_threads for every run (default: torch's choice)")
    p.add_argument("--isolate", action=argparse.BooleanOptionalAction, default=True,
                   help="run each configuration in a fresh interpreter (default: on)")
    p.add_argument("--timeout", type=float, default=1800.0,
                   help="seconds one isolated configuration may take")
    p.add_argument("--json", type=Path, default=None, help="write the records as a JSON list")
    p.add_argument("--csv", type=Path, default=None, help="write the records as CSV")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    for m in args.modes:
        if m not in ("eager", "compile"):
            p.error(f"--modes: unknown mode {m!r}; choose from eager, compile")
    for b in args.gym_backends:
        if b not in ("scalar", "batched"):
            p.error(f"--gym-backends: unknown backend {b!r}; choose from scalar, batched")
    if args.steps < 1 or args.warmup < 0 or args.substeps < 1 or args.repeats < 1:
        p.error("--steps, --substeps and --repeats must be >= 1, --warmup >= 0")
    if any(n < 1 for n in args.num_envs):
        p.error("--num-envs: sizes must be >= 1")
    return args


# ------------------------------------------------------------------ one configuration
def _max_rss_mb() -> float:
    # ru_maxrss is KiB on Linux, bytes on macOS.
    scale = 1.0 if sys.platform == "darwin" else 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale / 2**20


def _state_mb(sims) -> float:
    import torch

    total = 0
    for sim in sims:
        total += sum(v.numel() * v.element_size() for v in sim.state_dict().values()
                     if isinstance(v, torch.Tensor))
    return total / 2**20


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    """Time one configuration in this process; ``spec`` holds backend, num_envs, mode,
    device, steps, warmup, substeps and threads. Returns its record."""
    import gymnasium
    import numpy as np
    import torch

    from egac.sim.config import EnvConfig
    from egac.sim.env import ARAEnv
    from egac.sim.gym_adapter import ARAGymEnv, resolve_device

    if spec.get("threads"):
        torch.set_num_threads(int(spec["threads"]))
    n, device, mode = int(spec["num_envs"]), resolve_device(spec["device"]), spec["mode"]
    steps, warmup, substeps = int(spec["steps"]), int(spec["warmup"]), int(spec["substeps"])
    cuda = device.type == "cuda"

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize(device)

    gen = np.random.default_rng(0)
    pool_np = gen.uniform(-0.05, 0.05, (ACTION_POOL, n, 3)).astype(np.float32)
    # One eager step of a lone env first, so that torch's one-off lazy initialisation on
    # this device does not count as the measured env's memory.
    ARAEnv(EnvConfig(substeps=substeps), device=device).step(torch.zeros(1, 3, device=device))
    sync()
    if cuda:
        torch.cuda.reset_peak_memory_stats(device)
    rss0 = _max_rss_mb()

    if spec["backend"] == "native":
        pool = torch.from_numpy(pool_np).to(device)
        env = ARAEnv(EnvConfig(num_envs=n, compile=mode == "compile", substeps=substeps),
                     device=device, seed=0)
        env.check_finite = False  # the NaN guard host-syncs every step
        env.reset(seed=0)
        sims, step = [env], lambda i: env.step(pool[i % ACTION_POOL])
    elif spec["backend"] == "gym_sync":
        if mode != "eager":
            raise ValueError("the gym_sync backend runs eager only")
        envs = gymnasium.vector.SyncVectorEnv(
            [lambda: ARAGymEnv(env_cfg={"substeps": substeps}, device=device)] * n,
            autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)
        sims = [e.sim for e in envs.envs]
        spec = {**spec, "gym_backend": envs.envs[0].backend}  # what ARAGymEnv() picks
        for sim in sims:
            sim.check_finite = False
        envs.reset(seed=0)
        step = lambda i: envs.step(pool_np[i % ACTION_POOL])  # noqa: E731
    elif spec["backend"] == "gym_env":
        if mode != "eager" or n != 1:
            raise ValueError("the gym_env backend is one env, eager")
        import egac  # noqa: F401  (registers egac/ARA-v0)

        # As a user gets it: gymnasium's wrappers included, reset after an episode's end.
        single = gymnasium.make("egac/ARA-v0", env_cfg={"substeps": substeps}, device=device,
                                backend=spec["gym_backend"])
        if single.unwrapped.backend != spec["gym_backend"]:
            raise ValueError(f"asked for backend {spec['gym_backend']}, got "
                             f"{single.unwrapped.backend}")
        sims = [single.unwrapped.sim]
        sims[0].check_finite = False
        single.reset(seed=0)

        def step(i: int) -> None:
            _, _, terminated, truncated, _ = single.step(pool_np[i % ACTION_POOL][0])
            if terminated or truncated:
                single.reset()
    else:
        raise ValueError(f"unknown backend {spec['backend']!r}")

    sync()
    t = time.perf_counter()
    step(0)
    sync()
    first_step_s = time.perf_counter() - t
    t = time.perf_counter()
    for i in range(warmup):
        step(1 + i)
    sync()
    warmup_s = time.perf_counter() - t
    # The timed steps run in `repeats` equal chunks; the median chunk is the steady state,
    # which a burst of load from other processes on a shared machine moves less.
    repeats = max(1, min(int(spec.get("repeats", 1)), steps))
    chunk = steps // repeats
    chunk_s = []
    for r in range(repeats):
        t = time.perf_counter()
        for i in range(chunk):
            step(1 + warmup + r * chunk + i)
        sync()
        chunk_s.append((time.perf_counter() - t) / chunk)
    step_s = statistics.median(chunk_s)
    steps = chunk * repeats
    if cuda:
        peak, kind = torch.cuda.max_memory_allocated(device) / 2**20, "cuda_max_allocated"
    else:
        peak, kind = _max_rss_mb() - rss0, "cpu_max_rss_rise"
    return {
        "backend": spec["backend"],
        "gym_backend": spec.get("gym_backend"),
        "num_envs": n,
        "mode": mode,
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if cuda else provenance.cpu_model(),
        "steps": steps,
        "warmup": warmup,
        "repeats": repeats,
        "steps_per_s": n / step_s,
        "steps_per_s_best": n / min(chunk_s),
        "steps_per_s_worst": n / max(chunk_s),
        "step_ms": 1e3 * step_s,
        "first_step_s": first_step_s,
        "warmup_s": warmup_s,
        # Recompiles in the warm-up steps count too (a changed stride, say).
        "compile_s": (max(first_step_s + warmup_s - (1 + warmup) * step_s, 0.0)
                      if mode == "compile" else None),
        "peak_mem_mb": peak,
        "peak_mem_kind": kind,
        "state_mb": _state_mb(sims),
        "substeps": substeps,
        "check_finite": False,
        "isolated": bool(spec.get("isolated", False)),
        # 1, 5 and 15 minutes: how busy the shared machine was around this record.
        "loadavg_1_5_15": list(os.getloadavg()),
        **provenance.machine_info(),
    }


# ------------------------------------------------------------------------- reporting
def _fmt(x: Any, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_table(records: list[dict[str, Any]]) -> str:
    head = (f"{'backend':<15} {'device':<6} {'mode':<8} {'num_envs':>8} {'steps/s':>12} "
            f"{'ms/step':>10} {'compile_s':>9} {'peak_MB':>9} {'state_MB':>9}")
    lines = [head, "-" * len(head)]
    for r in records:
        name = r["backend"] + (f"/{r['gym_backend']}" if r.get("gym_backend") else "")
        if "error" in r:
            lines.append(f"{name:<15} {r['device']:<6} {r['mode']:<8} "
                         f"{r['num_envs']:>8}  error: {r['error']}")
            continue
        lines.append(
            f"{name:<15} {r['device']:<6} {r['mode']:<8} {r['num_envs']:>8} "
            f"{r['steps_per_s']:>12,.0f} {r['step_ms']:>10.3f} {_fmt(r['compile_s'], '9.1f')} "
            f"{r['peak_mem_mb']:>9.1f} {r['state_mb']:>9.3f}")
    ok = [r for r in records if "error" not in r]
    native = {(r["device"], r["num_envs"]): r for r in ok
              if r["backend"] == "native" and r["mode"] == "eager"}
    ratios = [(r["device"], r["num_envs"], native[(r["device"], r["num_envs"])]["steps_per_s"]
               / r["steps_per_s"]) for r in ok
              if r["backend"] == "gym_sync" and (r["device"], r["num_envs"]) in native]
    single = [r for r in ok if r["backend"] == "gym_env"]
    if single:
        lines.append("")
    for r in single:
        lines.append(f"gymnasium.make('egac/ARA-v0', backend={r['gym_backend']!r}) on "
                     f"{r['device']}: {r['step_ms']:.3f} ms per step (goal <= 0.3 ms)")
    if ratios:
        lines += ["", "native eager / gym_sync steps per second:"]
        lines += [f"  {d:<6} num_envs={n:<6} {x:8.1f}x" for d, n, x in ratios]
    if ok:
        r = ok[0]
        lines += ["", f"torch {r['torch']}, {r['cpu_model']}, {r['threads']} threads, "
                      f"substeps {r['substeps']}, check_finite off; peak_MB: "
                      + ", ".join(sorted({x['peak_mem_kind'] for x in ok}))]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark (CLI arguments as a list) and return its records."""
    args = parse_args(argv)
    if args.worker is not None:
        profiling.print_record(measure(json.loads(args.worker)))
        return []

    import torch

    devices = args.devices
    if devices is None:
        devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    sync_sizes = args.sync_num_envs
    if sync_sizes is None:
        sync_sizes = [n for n in args.num_envs if n <= SYNC_MAX_NUM_ENVS]
    sync_steps = args.sync_steps or min(args.steps, 10)

    specs = []
    common = {"warmup": args.warmup, "repeats": args.repeats, "substeps": args.substeps,
              "threads": args.threads, "isolated": args.isolate}
    for device in devices:
        if device.startswith("cuda") and not torch.cuda.is_available():
            print(f"skipping {device}: torch.cuda.is_available() is False", file=sys.stderr)
            continue
        for mode in args.modes:
            specs += [{"backend": "native", "num_envs": n, "mode": mode, "device": device,
                       "steps": args.steps, **common} for n in args.num_envs]
        specs += [{"backend": "gym_sync", "num_envs": n, "mode": "eager", "device": device,
                   "steps": sync_steps, **common} for n in sync_sizes]
        if args.gym_env:
            specs += [{"backend": "gym_env", "gym_backend": b, "num_envs": 1, "mode": "eager",
                       "device": device, "steps": args.steps, **common}
                      for b in args.gym_backends]

    records, git = [], provenance.code_version()
    for spec in specs:
        print(f"... {spec['backend']} {spec['device']} {spec['mode']} "
              f"num_envs={spec['num_envs']}", file=sys.stderr, flush=True)
        rec = (profiling.run_isolated(__file__, spec, args.timeout, spec) if args.isolate
               else profiling.run_here(measure, spec, spec))
        records.append({**rec, "git": git})
        if args.json:  # written as it goes, so a long run that is stopped keeps its results
            args.json.write_text(json.dumps(records, indent=2) + "\n")
    print(format_table(records))
    if args.json:
        args.json.write_text(json.dumps(records, indent=2) + "\n")
    if args.csv:
        profiling.write_csv(args.csv, records)
    return records


if __name__ == "__main__":
    main()
