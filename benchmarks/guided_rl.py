"""The guided-RL study: every guide on every learner, over seeds (README "Guides").

Trains ``--algos`` (DDPG, TD3, SAC) × ``--guides`` (none, arc, residual, jsrl, demos) ×
``--seeds`` seeds at ``--steps`` steps as real Hydra multiruns, one per guide (a guide's
keys are refused on the others' runs, so its settings go with its own multirun:
``python -m egac.train -m +algo=... guide=<g> seed=...``) through the joblib launcher
(``--launcher local``) or the population launcher (``--launcher population``: the unguided
learners and DDPG + arc train as populations, the other guided jobs run solo, saying why),
then prints per (learner, guide):

- **steps to the threshold**: environment steps until a group of four training episodes
  first averages a return ≥ ``--threshold`` (Fig. 7's measure; runs that never get there
  are censored at their budget, and an IQM they carry weight in is a lower bound "≥").
  Default: the threshold ``benchmarks/learning_efficiency.json`` measured (90% of the way
  from the random policy's return to the encourager's);
- **final return**: the mean return of the episodes ending in the last 10% of the budget;

as IQMs over seeds with 95% stratified-bootstrap intervals (Agarwal et al. 2021,
:mod:`egac.analysis`), and writes them with every run's numbers to ``--json``.

    python benchmarks/guided_rl.py                       # the study: 3 × 5 × 10 runs (hours)
    python benchmarks/guided_rl.py --smoke               # tiny budgets, two seeds, minutes
    python benchmarks/guided_rl.py --dry-run             # print the multirun only

Training returns credit the guide as well as the learner while a guide acts (README
"Guides"); ``benchmarks/guide_effect.py`` splits them by step window. A rerun on the same
``--out`` trains everything again (a new sweep dir).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from egac import analysis

HERE = Path(__file__).resolve().parent
SMOKE = ["+experiment=smoke", "train.final_eval_episodes=0"]
"""The ``--smoke`` overrides: tiny networks and budgets (conf/experiment/smoke.yaml)."""
SMOKE_GUIDE = {"arc": ["algo.arc.cutoff_step=150"], "demos": ["algo.demos.steps=120"],
               "jsrl": ["algo.jsrl.h0=40", "algo.jsrl.window=4"]}
"""Per guide, with ``--smoke``: settings under which the guide acts within 200 steps."""
TAIL = 0.1


def default_threshold() -> float:
    """The threshold learning_efficiency.py measured for the same task, else Eg-ac's
    paper-setting value of RESULTS.md."""
    path = HERE / "learning_efficiency.json"
    if path.exists():
        return float(json.loads(path.read_text())["threshold"]["threshold"])
    return -8.492


def multirun(args: argparse.Namespace, guide: str, sweep_dir: Path) -> list[str]:
    """The ``python -m egac.train -m`` command line of ``guide``'s runs."""
    seeds = ",".join(str(s) for s in range(args.seeds))
    cmd = [sys.executable, "-m", "egac.train", "-m", f"+algo={args.algos}",
           f"guide={guide}", f"seed={seeds}", f"train.total_steps={args.steps}",
           "train.progress_bar=false", f"hydra.sweep.dir={sweep_dir / guide}"]
    if args.launcher == "local":
        cmd += ["hydra/launcher=local", f"hydra.launcher.n_jobs={args.n_jobs}"]
    else:
        cmd += ["hydra/launcher=population"]
    if args.smoke:
        cmd += [*SMOKE, *SMOKE_GUIDE.get(guide, [])]
    return cmd + list(args.extra)


def guide_of(run_dir: Path) -> str:
    """``algo.guide`` of a run, from the config egac recorded in ``.hydra/``."""
    cfg = yaml.safe_load((run_dir / ".hydra" / "config.yaml").read_text()) or {}
    return str((cfg.get("algo") or {}).get("guide", "none"))


def per_run(sweep_dir: Path, threshold: float) -> pd.DataFrame:
    """One row per run: learner, guide, seed, steps to the threshold (and whether
    censored), final return, episodes."""
    data = analysis.load(sweep_dir, tags=())
    steps = analysis.steps_to_threshold(data, threshold).set_index("run")
    final = analysis.final_returns(data, TAIL).set_index("run")["final_return"]
    summary = analysis.run_summary(data).set_index("run")
    rows = []
    for r in data.runs.itertuples(index=False):
        guide = guide_of(Path(r.path))
        rows.append({"run": r.run, "algo": r.algo, "guide": guide,
                     "label": f"{r.algo}+{guide}", "seed": r.seed,
                     "steps": float(steps.at[r.run, "steps"]),
                     "censored": bool(steps.at[r.run, "censored"]),
                     "final_return": float(final.get(r.run, math.nan)),
                     "episodes": float(summary.at[r.run, "episodes"])})
    return pd.DataFrame(rows)


def summarize(runs: pd.DataFrame, reps: int) -> pd.DataFrame:
    """IQM and interval of the steps to the threshold and the final return per label."""
    steps = analysis.aggregate(runs, "steps", by="label", reps=reps)
    final = analysis.aggregate(runs.assign(censored=False).dropna(subset=["final_return"]),
                               "final_return", by="label", reps=reps)
    return steps.merge(final, on="label", how="outer", suffixes=("_steps", "_final"))


def render(table: pd.DataFrame) -> str:
    lines = ["| learner+guide | runs | steps to threshold, IQM [95% CI] | censored | "
             "final return, IQM [95% CI] |", "|---|---|---|---|---|"]
    for r in table.itertuples(index=False):
        lb = "≥ " if r.censored_in_iqm_steps else ""
        lines.append(f"| {r.label} | {r.runs_steps} | {lb}{r.iqm_steps:.0f} "
                     f"[{r.ci_low_steps:.0f}, {r.ci_high_steps:.0f}] | {r.censored_steps} | "
                     f"{r.iqm_final:.2f} [{r.ci_low_final:.2f}, {r.ci_high_final:.2f}] |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algos", default="ddpg,td3,sac")
    p.add_argument("--guides", default="none,arc,residual,jsrl,demos")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--steps", type=int, default=20_000, help="N (setting 3)")
    p.add_argument("--threshold", type=float, default=None)
    p.add_argument("--launcher", choices=("local", "population"), default="local")
    p.add_argument("--n-jobs", type=int, default=len(os.sched_getaffinity(0)))
    p.add_argument("--out", type=Path, default=None,
                   help="default runs/guided_rl (runs/guided_rl_smoke with --smoke)")
    p.add_argument("--json", type=Path, default=None, help="default <out>/guided_rl.json")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replicates")
    p.add_argument("--smoke", action="store_true",
                   help="tiny networks and budgets (200 steps), two seeds: checks the "
                        "pipeline, its numbers mean nothing")
    p.add_argument("--dry-run", action="store_true", help="print the multirun and stop")
    p.add_argument("extra", nargs="*", help="more Hydra overrides for every run")
    args = p.parse_args(argv)
    if args.smoke:
        args.seeds, args.steps = min(args.seeds, 2), 200
    out = args.out or Path("runs") / ("guided_rl_smoke" if args.smoke else "guided_rl")
    threshold = args.threshold if args.threshold is not None else default_threshold()
    sweep_dir = (out / time.strftime("%Y-%m-%d_%H-%M-%S")).absolute()
    cmds = [multirun(args, g, sweep_dir) for g in args.guides.split(",")]
    for cmd in cmds:
        print(" ".join(cmd))
    if args.dry_run:
        return {"commands": cmds}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for cmd in cmds:
        proc = subprocess.run(cmd, env=env)
        if proc.returncode != 0:
            raise SystemExit(f"a multirun failed (exit {proc.returncode}): {' '.join(cmd)}")
    runs = per_run(sweep_dir, threshold)
    table = summarize(runs, args.reps)
    print(f"\nthreshold {threshold:.3f} (episode return, groups of {analysis.GROUP_SIZE}), "
          f"{args.steps} steps, {args.seeds} seeds\n")
    print(render(table))
    report = {"threshold": threshold, "steps": args.steps, "seeds": args.seeds,
              "smoke": args.smoke, "commands": cmds, "sweep_dir": str(sweep_dir),
              "summary": table.to_dict(orient="records"),
              "runs": runs.to_dict(orient="records")}
    path = args.json or out / "guided_rl.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, default=str))
    print(f"\nwrote {path}")
    return report


if __name__ == "__main__":
    main()
