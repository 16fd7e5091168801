"""One sweep, two launchers (issue 12): wall time through ``hydra/launcher=local`` (joblib,
one job per core) and through ``hydra/launcher=population``, same machine, same session,
and whether the two sweeps learn the same thing.

The sweep is ``--runs`` Eg-ac runs at the paper's settings (seeds 0 .. R−1, N =
``--steps``), each ending with its final evaluation (``train.final_eval_episodes``), as a
real ``python -m egac.train -m`` multirun per launcher. Printed and written (``--json``):

- wall time of each sweep, the speed-up, and the sweep's own floor: every member update's
  matrix products at the batched product rate plus its optimiser traffic at the memory
  bandwidth, both measured in this process (``bench_population.py``'s definitions), spread
  over the cores;
- agreement, per run of each sweep: the steps until a group of 4 episodes first averages
  a return ≥ ``--threshold`` (RESULTS.md's "learned") and the mean return of the final 10%
  of the budget; population / solo as a ratio of IQMs with a 95% stratified-bootstrap
  interval (egac.analysis), which should contain 1.

A launcher may carry a precision, ``population:bf16`` (``algo.precision=bf16`` for its
runs, written to ``<out>/population_bf16``): each sweep that is not ``local`` is compared
with the ``local`` one, whose precision is the baseline (fp32 unless it says otherwise).

    python benchmarks/bench_sweep.py [--runs 16] [--steps 20000]
        [--launchers local,population,population:bf16] [--processes 1]
        [--out runs/bench_sweep] [--json benchmarks/results_sweep_cpu.json] [--extra "..."]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_population import ADAM_POLYAK_BYTES, bandwidth, bmm_rate

from egac import analysis, provenance
from egac.compose import compose_config
from egac.flops import critic_layers, gemm_flops, update_gemms

ROOT = Path(__file__).resolve().parents[1]
THRESHOLD = -8.49
"""RESULTS.md's "learned": random −76.7 + 0.9 × (encourager −0.915 − random)."""


def cores() -> int:
    return len(os.sched_getaffinity(0))


def sweep_command(launcher: str, runs: int, steps: int, out: Path, extra: list[str],
                  processes: int = 1) -> list[str]:
    cmd = [sys.executable, "-m", "egac.train", "-m", "+algo=egac", f"seed=range({runs})",
           f"train.total_steps={steps}", "train.progress_bar=false", *extra,
           f"hydra.sweep.dir={out}"]
    if launcher == "local":
        return [*cmd, "hydra/launcher=local", f"hydra.launcher.n_jobs={min(cores(), runs)}"]
    return [*cmd, "hydra/launcher=population", f"hydra.launcher.processes={processes}",
            f"hydra.launcher.threads={max(1, cores() // processes)}"]


LAUNCHERS = ("local", "population")
PRECISIONS = ("fp32", "bf16")


def parse_launcher(spec: str) -> tuple[str, str, str]:
    """``local``, ``population``, either with ``:bf16`` -> (launcher, precision, the sweep's
    name: its directory under ``--out`` and its label)."""
    launcher, _, precision = spec.partition(":")
    precision = precision or "fp32"
    if launcher not in LAUNCHERS or precision not in PRECISIONS:
        raise SystemExit(f"--launchers: {spec!r} is not one of {', '.join(LAUNCHERS)}, "
                         f"optionally with :{' or :'.join(PRECISIONS)}")
    return launcher, precision, launcher if precision == "fp32" else f"{launcher}_{precision}"


def floor_s(runs: int, steps: int, extra: list[str]) -> dict[str, float]:
    """The sweep's floor (module doc), from rates measured now on all cores."""
    cfg = compose_config(["+algo=egac", f"train.total_steps={steps}", *extra])
    a = cfg.algo
    critic = critic_layers(9, 3, a.critic_state_hidden, a.critic_action_hidden,
                           a.critic_joint_hidden)
    flops = gemm_flops(update_gemms("egac", 9, 3, a.actor_hidden, critic, a.batch_size))
    updates = (steps - a.learning_starts + 1) * cfg.train.updates_per_step
    dims = [[9, *a.actor_hidden, 3], [9, *a.critic_state_hidden],
            [3, *a.critic_action_hidden],
            [a.critic_state_hidden[-1] + a.critic_action_hidden[-1], *a.critic_joint_hidden, 1]]
    params = sum(i * o + o for d in dims for i, o in itertools.pairwise(d))
    torch.set_num_threads(cores())
    dtype = torch.bfloat16 if "algo.precision=bf16" in extra else torch.float32
    rate, gbps = bmm_rate(min(runs, 64), a.batch_size, dtype), bandwidth()
    per_update = flops / (rate * 1e9) + ADAM_POLYAK_BYTES * params / (gbps * 1e9)
    return {"floor_s": runs * updates * per_update, "bmm_gflops_all_cores": rate,
            "bandwidth_gbps_all_cores": gbps, "updates_per_run": updates}


def earlier_timing(path: Path) -> dict[str, Any]:
    """The sweeps' wall times an earlier invocation wrote to ``path`` (``--json``), with the
    command, date, commit and machine that timed them: each finished sweep's time is written
    as soon as it ends, so ``--analyse-only`` after an interrupted measurement still reports
    the sweeps that finished, credited to the run that measured them."""
    try:
        earlier = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"--json {path}: cannot read the earlier wall times ({e}); "
                         "move it aside to analyse without them") from e
    timed = earlier.get("timed") or {k: earlier.get(k)
                                     for k in ("command", "date", "commit", "machine")}
    return {"wall_s": {str(k): float(v) for k, v in earlier.get("wall_s", {}).items()},
            "timed": timed}


def run_table(data: analysis.SweepData, threshold: float) -> pd.DataFrame:
    """Per run: the steps to ``threshold`` (:func:`analysis.steps_to_threshold`) and the
    final-10% return, the two values whose agreement is measured."""
    return analysis.steps_to_threshold(data, threshold).merge(
        analysis.final_returns(data)[["run", "final_return"]], on="run")


def agreement(dirs: dict[str, Path], threshold: float) -> dict[str, Any]:
    tables = []
    for launcher, d in dirs.items():
        tables.append(run_table(analysis.load(d), threshold).assign(algo=launcher))
    per_run = pd.concat(tables, ignore_index=True)
    out: dict[str, Any] = {"per_run": per_run.to_dict("records")}
    if "local" not in dirs:
        return out
    for name in dirs:
        if name == "local":
            continue
        out[name] = {value: analysis.ratio(per_run, name, "local", value)
                     for value in ("steps", "final_return")}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--launchers", default="local,population")
    p.add_argument("--out", type=Path, default=Path("runs/bench_sweep"))
    p.add_argument("--processes", type=int, default=1,
                   help="the population launcher's hydra.launcher.processes: populations "
                        "side by side, the cores shared out among them as threads")
    p.add_argument("--extra", type=shlex.split, default=["env.compile=true"],
                   help="overrides for every run (default: the studies' env.compile=true)")
    p.add_argument("--threshold", type=float, default=THRESHOLD)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--analyse-only", action="store_true",
                   help="skip training; read the sweeps already in --out")
    args = p.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=ROOT).stdout.strip()
    record: dict[str, Any] = {
        "command": "python benchmarks/bench_sweep.py " + shlex.join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit,
        "machine": provenance.machine_summary(),
        "torch": torch.__version__, "runs": args.runs, "steps": args.steps,
        "extra": args.extra, "processes": args.processes, "wall_s": {}}
    if args.analyse_only and args.json and args.json.exists():
        record.update(earlier_timing(args.json))
    dirs = {}
    precisions = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    for spec in args.launchers.split(","):
        launcher, precision, name = parse_launcher(spec)
        out = (args.out if args.out.is_absolute() else ROOT / args.out) / name
        dirs[name], precisions[name] = out, precision
        if args.analyse_only:
            continue
        extra = [*args.extra, *([f"algo.precision={precision}"] if precision != "fp32" else [])]
        cmd = sweep_command(launcher, args.runs, args.steps, out, extra, args.processes)
        print("$", shlex.join(cmd), flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run(cmd, env=env, cwd=ROOT).returncode
        record["wall_s"][name] = time.perf_counter() - t0
        print(f"{name}: exit {rc}, {record['wall_s'][name]:.0f} s", flush=True)
        if rc != 0:
            raise SystemExit(f"{name} sweep failed (exit {rc})")
        if args.json:  # a later sweep cut short keeps this one's time: --analyse-only reads it
            args.json.write_text(json.dumps({**record, "partial": True}, indent=1, default=str))
    record["wall_s"] = {k: v for k, v in record["wall_s"].items() if k in dirs}
    record["precision"] = precisions
    baseline = precisions.get("local", "fp32")
    record["floor"] = {p: floor_s(args.runs, args.steps,
                                  [*args.extra, *([f"algo.precision={p}"] if p != "fp32" else [])])
                       for p in sorted({baseline, *precisions.values()})}
    record.update(record["floor"][baseline])
    record["agreement"] = agreement(dirs, args.threshold)
    w = record["wall_s"]
    print(f"\nsweep: {args.runs} Eg-ac runs × N = {args.steps}, {cores()} cores")
    for name, sec in w.items():
        fl = record["floor"][precisions[name]]["floor_s"]
        print(f"  {name:<16} {sec:8.0f} s  ({sec / fl:.1f}× its {precisions[name]} floor)")
    for p, fl in record["floor"].items():
        print(f"  floor {p:<10} {fl['floor_s']:8.0f} s")
    record["speedup"] = {name: w["local"] / sec for name, sec in w.items()
                         if name != "local" and "local" in w}
    for name, x in record["speedup"].items():
        print(f"  {name} is {x:.2f}× faster than joblib")
    for name in dirs:
        for value, r in record["agreement"].get(name, {}).items():
            print(f"  {value}: {name} / local = {r['ratio']:.3f} "
                  f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}] (95% bootstrap)")
    if args.json:
        args.json.write_text(json.dumps(record, indent=1, default=str))
    print("\n" + markdown(record))


def markdown(record: dict[str, Any]) -> str:
    """The RESULTS.md rows of one measurement."""
    lines = [f"Command: `{record['command']}` — {record['date']}, commit {record['commit']}, "
             f"{record['machine']}, torch {record['torch']}.", "",
             "| sweep | precision | wall time | × joblib | × its floor | steps to threshold "
             "(IQM) | final-10% return (IQM) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    if "timed" in record:
        t = record["timed"]
        lines[1:1] = ["", f"Wall times from `{t['command']}` — {t['date']}, commit {t['commit']}, "
                          f"{t['machine']}."]
    per_run = pd.DataFrame(record["agreement"]["per_run"])
    floors = record["floor"]
    for name, wall in record["wall_s"].items():
        g = per_run[per_run["algo"] == name]
        p = record["precision"][name]
        speed = record["speedup"].get(name)
        lines.append(f"| {name} | {p} | {wall / 60:.1f} min | "
                     f"{'' if speed is None else f'{speed:.2f}'} | "
                     f"{wall / floors[p]['floor_s']:.1f} | "
                     f"{analysis.iqm(g['steps']):,.0f} ({int(g['censored'].sum())} censored) | "
                     f"{analysis.iqm(g['final_return']):.2f} |")
    for p, fl in floors.items():
        lines.append(f"| floor | {p} | {fl['floor_s'] / 60:.1f} min | | 1 | | |")
    for name, ratios in record["agreement"].items():
        if name == "per_run":
            continue
        for value, r in ratios.items():
            lines.append(f"\n{name} / local (joblib), {value}: {r['ratio']:.3f} "
                         f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}] (95% stratified bootstrap, "
                         f"{r['runs_numerator']} + {r['runs_denominator']} runs)")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
