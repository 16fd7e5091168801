"""The pace check (issue 12): a population and solo runs side by side, one per core, so that
both see the same machine speed.

A sweep timed through one launcher and then the other (``bench_sweep.py``) compares two
stretches of wall time; on a machine whose speed moves by up to ~2× within an hour (the
Zen 4 of RESULTS.md) that comparison measures the machine as much as the launchers. Here
both sides run at once:

- one population of ``--members`` runs (seeds 0 … K−1) in one process on one thread:
  ``hydra/launcher=population hydra.launcher.processes=1 hydra.launcher.threads=1``;
- beside it, one joblib worker (``hydra/launcher=local hydra.launcher.n_jobs=1``, one
  thread) training solo runs of the same config one after another (seeds 0, 1, …),
  stopped when the population ends.

Each side's pace is member-steps per second on its one core: the population's K × N over
its command's wall time (its compile and final evaluations included), the solo side's N
per finished run over that run's time (``.hydra/config.yaml`` written to
``final_eval.csv`` written: its compile and evaluation included). Their ratio is the
population's speed-up per core — what a sweep through ``hydra/launcher=population
hydra.launcher.processes=<cores>`` gains over joblib with one job per core, with the
machine's drift taken out. Where no solo run has finished when the population ends, the
first one is waited for (said in the output: it then ran its end alone).

Beside it, ``steady``: each side's pace over the second half of its runs, read from their
``time/time_elapsed`` scalars (ms per member-step, ms per step), which leaves out what a
run pays once — a process's start, compiles, the final evaluation — and so tells the
loop's speed-up apart from the fixed costs that the run length weighs.

Each member that a solo run repeats (same seed) is compared with it, episode by episode
(``compare_sweeps.compare``): "same" means the population learned what the
solo run learned bit for bit; a step says where rounding made them part. And what both
learned: steps to the return threshold and final-10% return per seed and on average
(the same comparison's per-run table; a handful of seeds, not a statistical comparison: that is
``bench_sweep.py``'s and ``ab_commits.py``'s).

    python benchmarks/pace_check.py [--members 8] [--solo-runs 12] [--steps 20000]
        [--algo egac] [--precision fp32|bf16] [--solo-precision fp32]
        [--extra "env.compile=true"] [--out runs/pace] [--json F]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_sweep import THRESHOLD
from compare_sweeps import compare

from egac import analysis, provenance

ROOT = Path(__file__).resolve().parents[1]
PRECISIONS = ("fp32", "bf16")


def commands(args: argparse.Namespace, out: Path) -> dict[str, list[str]]:
    """The two sides' multirun commands (module doc)."""
    base = [sys.executable, "-m", "egac.train", "-m", f"+algo={args.algo}",
            f"train.total_steps={args.steps}", "train.progress_bar=false", *args.extra]

    def precision(p: str) -> list[str]:
        return [] if p == "fp32" else [f"algo.precision={p}"]

    return {
        "population": [*base, *precision(args.precision), f"seed=range({args.members})",
                       f"hydra.sweep.dir={out / 'population'}", "hydra/launcher=population",
                       "hydra.launcher.processes=1", "hydra.launcher.threads=1"],
        "solo": [*base, *precision(args.solo_precision), f"seed=range({args.solo_runs})",
                 f"hydra.sweep.dir={out / 'local'}", "hydra/launcher=local",
                 "hydra.launcher.n_jobs=1"],
    }


def run_dirs(sweep_dir: Path) -> list[Path]:
    """The run dirs of a sweep (named from their overrides, conf/config.yaml), in the order
    they started (their ``.hydra/config.yaml`` written)."""
    found = sweep_dir.glob("*/.hydra/config.yaml") if sweep_dir.is_dir() else []
    return [c.parents[1] for c in sorted(found, key=lambda c: c.stat().st_mtime)]


def seed_of(run_dir: Path) -> int:
    return int(OmegaConf.load(run_dir / ".hydra" / "config.yaml").seed)


def finished_runs(sweep_dir: Path) -> list[dict[str, Any]]:
    """The solo runs of ``sweep_dir`` that wrote their final evaluation, in the order they
    started, each with its seed and its time from its config written to its final
    evaluation written."""
    runs = []
    for run in run_dirs(sweep_dir):
        final = run / "final_eval.csv"
        if final.exists():
            runs.append({"run": run.name, "seed": seed_of(run),
                         "wall_s": round(final.stat().st_mtime
                                         - (run / ".hydra" / "config.yaml").stat().st_mtime, 1)})
    return runs


def agreement(population: Path, local: Path, runs: list[dict[str, Any]],
              threshold: float = THRESHOLD) -> dict[str, Any]:
    """Per seed both sides trained (the finished solo ``runs``), through
    ``compare_sweeps.compare``: ``same_as_solo``, ``"same"`` where every episode is equal,
    else the step at which the runs part; and ``learning``, what each side's run learned
    (the steps until a group of 4 episodes first averages a return ≥ ``threshold``,
    censored: never; the final-10% return) and both sides' means over those seeds. The
    solo run stopped mid-way is left out."""
    cmp = compare(population, local, ("population", "solo"), threshold)
    seeds = {r["seed"] for r in runs}
    paired = [q for q in cmp["paired"] if q["seed"] in seeds]
    shared = {q["seed"] for q in paired}
    table = pd.DataFrame([r for r in cmp["per_run"] if r["seed"] in shared])

    def number(x: Any) -> float | None:  # JSON has no NaN: a run with no episode in its
        return None if pd.isna(x) else float(x)  # final 10% has no final return

    per_seed = {str(seed): {side: {"steps": number(row["steps"]),
                                   "censored": bool(row["censored"]),
                                   "final_return": number(row["final_return"])}
                            for side, row in ((r["algo"], r) for r in table.to_dict("records")
                                              if r["seed"] == seed)}
                for seed in sorted(shared)}
    means = {side: {v: number(g[v].mean()) for v in ("steps", "final_return")}
             for side, g in table.groupby("algo")} if shared else {}
    return {"same_as_solo": {str(q["seed"]): "same" if q["parts_at_step"] is None
                             else int(q["parts_at_step"]) for q in paired},
            "learning": {"threshold": threshold, "per_seed": per_seed, "mean": means}}


def steady_pace(run_dir: Path, from_step: int) -> float | None:
    """A run's milliseconds per env step from ``from_step`` (its first log point there or
    after) to its last log point, read from its ``time/time_elapsed`` scalars: the pace of
    its loop with what every run pays once (start, compiles, final evaluation) left out.
    None where fewer than two points lie in that window."""
    t = analysis.read_scalars(run_dir, ["time/time_elapsed"])
    t = t[t["step"] >= from_step].sort_values("step")
    if len(t) < 2 or t["step"].iloc[-1] == t["step"].iloc[0]:
        return None
    return float(1e3 * (t["value"].iloc[-1] - t["value"].iloc[0])
                 / (t["step"].iloc[-1] - t["step"].iloc[0]))


def steady(population: Path, local: Path, runs: list[dict[str, Any]], members: int,
           steps: int) -> dict[str, Any]:
    """Both sides' pace over the second half of their runs (:func:`steady_pace`, from step
    ``steps // 2``): the population's milliseconds per member-step (its members share one
    loop: the median member's pace over ``members``), the finished solo runs' mean
    milliseconds per step, and their ratio, the per-core speed-up of the loop alone."""
    from_step = steps // 2
    pop = [p for p in (steady_pace(d, from_step) for d in run_dirs(population))
           if p is not None]
    solo = [p for p in (steady_pace(local / r["run"], from_step) for r in runs)
            if p is not None]
    pop_ms = float(pd.Series(pop).median()) / members if pop else None
    solo_ms = sum(solo) / len(solo) if solo else None
    return {"from_step": from_step, "population_ms_per_member_step": _round(pop_ms),
            "solo_ms_per_step": _round(solo_ms),
            "population_over_solo": (round(solo_ms / pop_ms, 3)
                                     if pop_ms and solo_ms else None)}


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


def stop(proc: subprocess.Popen) -> None:
    """Stop the solo side: its whole process group (joblib's worker included)."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass


def measure(args: argparse.Namespace, argv: list[str]) -> dict[str, Any]:
    out = args.out if args.out.is_absolute() else ROOT / args.out
    for side in ("population", "local"):
        if (out / side).exists():  # never train over an earlier check's runs
            raise SystemExit(f"--out {provenance.relative_path(out)}: {side}/ is already there "
                             "(an earlier check); name a new --out, or move it aside")
    cmds = commands(args, out)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    out.mkdir(parents=True, exist_ok=True)
    logs = {name: open(out / f"{name}.log", "w") for name in cmds}  # noqa: SIM115
    for cmd in cmds.values():
        print(f"$ OMP_NUM_THREADS=1 {shlex.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    solo = subprocess.Popen(cmds["solo"], env=env, cwd=ROOT, stdout=logs["solo"],
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        rc = subprocess.run(cmds["population"], env=env, cwd=ROOT, stdout=logs["population"],
                            stderr=subprocess.STDOUT).returncode
        population_s = time.perf_counter() - t0
        if rc != 0:
            raise SystemExit(f"the population failed (exit {rc}); its log: "
                             f"{provenance.relative_path(logs['population'].name)}")
        # The solo side ended before the population (out of seeds, or a run failed): it
        # idled meanwhile.
        solo_ended_early = solo.poll()
        waited = False
        while not finished_runs(out / "local") and solo.poll() is None:
            waited = True  # no solo run finished yet: wait for the first one
            time.sleep(1)
    finally:
        stop(solo)
        for f in logs.values():
            f.close()
    runs = finished_runs(out / "local")
    if not runs:
        raise SystemExit("no solo run finished (its log: "
                         f"{provenance.relative_path(logs['solo'].name)})")
    pop_pace = args.members * args.steps / population_s
    solo_pace = args.steps * len(runs) / sum(r["wall_s"] for r in runs)
    return {
        "what": "pace check (benchmarks/pace_check.py): one population beside one joblib "
                "worker running solo runs one after another, one per core, started together",
        "command": "python benchmarks/pace_check.py " + shlex.join(argv),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": provenance.code_version(), "machine": provenance.machine_summary(),
        "algo": args.algo, "members": args.members, "steps": args.steps,
        "precision": args.precision, "solo_precision": args.solo_precision,
        "extra": args.extra, "out": provenance.relative_path(out),
        **{f"{name}_command": "OMP_NUM_THREADS=1 python " + shlex.join(
            c.replace(f"{ROOT}/", "") for c in cmd[1:]) for name, cmd in cmds.items()},
        "timing": "population: wall time of its command; solo runs: .hydra/config.yaml "
                  "written to final_eval.csv written",
        "population_wall_s": round(population_s, 1),
        "population_member_steps_per_s": round(pop_pace, 2),
        "solo_runs": runs, "solo_steps_per_s": round(solo_pace, 2),
        "waited_for_first_solo_run": waited, "solo_side_ended_early_exit": solo_ended_early,
        "population_over_solo_per_core": round(pop_pace / solo_pace, 3),
        "steady": steady(out / "population", out / "local", runs, args.members, args.steps),
        **agreement(out / "population", out / "local", runs),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--members", type=int, default=8)
    p.add_argument("--solo-runs", type=int, default=12,
                   help="seeds queued on the solo side (more than can finish meanwhile)")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--algo", default="egac")
    p.add_argument("--precision", choices=PRECISIONS, default="fp32",
                   help="the population's algo.precision")
    p.add_argument("--solo-precision", choices=PRECISIONS, default="fp32")
    p.add_argument("--extra", type=shlex.split, default=["env.compile=true"],
                   help="overrides for both sides (default: the studies' env.compile=true)")
    p.add_argument("--out", type=Path, default=Path("runs/pace"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.members < 1 or args.solo_runs < 1 or args.steps < 1:
        p.error("--members, --solo-runs and --steps must be positive")
    record = measure(args, sys.argv[1:] if argv is None else argv)
    print(f"\npopulation of {args.members} ({args.precision}): "
          f"{record['population_wall_s']:.0f} s, "
          f"{record['population_member_steps_per_s']:.1f} member-steps/s")
    print(f"solo ({args.solo_precision}): {len(record['solo_runs'])} runs, "
          + ", ".join(f"{r['wall_s']:.0f}" for r in record["solo_runs"])
          + f" s, {record['solo_steps_per_s']:.1f} steps/s"
          + (" (waited for the first to finish)" if record["waited_for_first_solo_run"] else ""))
    if record["solo_side_ended_early_exit"] is not None:
        print(f"warning: the solo side ended (exit {record['solo_side_ended_early_exit']}) "
              f"before the population did and idled: queue more than {args.solo_runs} seeds "
              "with --solo-runs, or see solo.log in --out")
    print(f"population / solo per core: {record['population_over_solo_per_core']:.3f}")
    st = record["steady"]
    if st["population_over_solo"] is not None:
        print(f"from step {st['from_step']} on (start, compiles and evaluations left out): "
              f"population {st['population_ms_per_member_step']:.2f} ms per member-step, "
              f"solo {st['solo_ms_per_step']:.2f} ms per step, "
              f"population / solo {st['population_over_solo']:.3f}")
    print("same episodes as the solo run of its seed: "
          + (", ".join(f"seed {s}: {v if v == 'same' else f'parts at step {v}'}"
                       for s, v in record["same_as_solo"].items()) or "no seed on both sides"))
    for side, m in record["learning"]["mean"].items():
        print(f"{side}: steps to {THRESHOLD} {m['steps']:,.0f}, final-10% return "
              f"{m['final_return'] if m['final_return'] is None else round(m['final_return'], 3)}"
              " (means over the seeds both sides trained)")
    if args.json:
        args.json.write_text(json.dumps(record, indent=1, allow_nan=False))
    return record


if __name__ == "__main__":
    main()
