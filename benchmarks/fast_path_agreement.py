"""Do runs with the compiled update learn as runs with the eager update do? (issue 6)

The compiled update (``algo.compile=true``, egac/algos/functional.py) computes what the
uncompiled one (``algo.compile=false``; before the single-update rewrite, the autograd +
``torch.optim`` update) computes to floating-point rounding, not bit for bit, so two runs
of one seed drift apart over thousands of updates (chaotically: Adam turns rounding noise
in near-zero gradients into steps of size lr). The claim to check is therefore statistical:
over seeds, the two paths give the same learning curves. This script compares two sets of
training runs — any run or sweep directories that :func:`egac.analysis.load` reads, one per
path — on

- steps and wall time to a return threshold (four-episode groups, censored runs kept at
  their budget), IQM per path with a 95% stratified-bootstrap interval, and the ratio
  compiled / eager with its interval (1 inside the interval: no difference detected);
- the mean episode return over the last ``--final-fraction`` of each run's budget;
- a two-sided permutation test of the difference in mean steps to threshold;
- seed by seed, where both sets have a seed.

    python benchmarks/fast_path_agreement.py --eager runs/le_eager_partial/sweeps/compare \\
        --compiled runs/learning_efficiency/sweeps/compare --algo ddpg --threshold -8.492

Prints a table; ``--json`` writes every number.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from egac import analysis, provenance


def load_path(root: Path, algo: str, label: str) -> analysis.SweepData:
    everything = analysis.load(root)
    data = analysis.subset(everything, everything.runs["algo"] == algo)
    if data.runs.empty:
        raise SystemExit(f"{root}: no runs of algo {algo!r} (found "
                         f"{', '.join(sorted(everything.runs['algo'].unique()))})")
    # Finished runs only: a run whose episodes stop short of its budget was interrupted.
    last = data.episodes.groupby("run")["step"].max()
    data = analysis.subset(data, data.runs["run"].map(last).fillna(0)
                           >= 0.98 * data.runs["total_steps"].astype(float))
    for df in (data.runs, data.scalars, data.episodes):
        df["algo"] = label
        df["run"] = label + "/" + df["run"]
    return data


def permutation_p(a: np.ndarray, b: np.ndarray, reps: int, seed: int) -> float:
    """Two-sided p-value of |mean(a) − mean(b)| under random relabelling."""
    rng = np.random.default_rng(seed)
    both = np.concatenate([a, b])
    observed = abs(a.mean() - b.mean())
    hits = 0
    for _ in range(reps):
        perm = rng.permutation(both)
        hits += abs(perm[: len(a)].mean() - perm[len(a):].mean()) >= observed - 1e-12
    return (hits + 1) / (reps + 1)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--eager", type=Path, required=True, help="runs with algo.compile=false")
    p.add_argument("--compiled", type=Path, required=True, help="runs with algo.compile=true")
    p.add_argument("--algo", default="ddpg")
    p.add_argument("--threshold", type=float, required=True,
                   help="episode-return threshold (e.g. the learning-efficiency study's)")
    p.add_argument("--final-fraction", type=float, default=0.1)
    p.add_argument("--reps", type=int, default=10_000)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)

    parts = [load_path(args.eager, args.algo, "eager"),
             load_path(args.compiled, args.algo, "compiled")]
    data = analysis.SweepData(root=args.compiled,
                              runs=pd.concat([d.runs for d in parts], ignore_index=True),
                              scalars=parts[0].scalars,
                              episodes=pd.concat([d.episodes for d in parts], ignore_index=True))
    per_run = analysis.steps_to_threshold(data, args.threshold)
    final = analysis.final_returns(data, args.final_fraction)
    out: dict[str, Any] = {"algo": args.algo, "threshold": args.threshold,
                           "eager": provenance.relative_path(args.eager),
                           "compiled": provenance.relative_path(args.compiled)}
    out["steps"] = analysis.aggregate(per_run, "steps", reps=args.reps).to_dict("records")
    out["wall_time"] = analysis.aggregate(per_run, "wall_time", reps=args.reps).to_dict(
        "records")
    out["final_return"] = analysis.aggregate(final, "final_return", reps=args.reps).to_dict(
        "records")
    out["ratio_steps"] = analysis.ratio(per_run, "compiled", "eager", "steps", reps=args.reps)
    out["ratio_wall_time"] = analysis.ratio(per_run, "compiled", "eager", "wall_time",
                                            reps=args.reps)
    x = {k: per_run.loc[per_run["algo"] == k, "steps"].to_numpy(float)
         for k in ("eager", "compiled")}
    out["permutation_p_steps"] = permutation_p(x["compiled"], x["eager"], args.reps, 0)
    f = {k: final.loc[final["algo"] == k, "final_return"].to_numpy(float)
         for k in ("eager", "compiled")}
    out["permutation_p_final_return"] = permutation_p(f["compiled"], f["eager"], args.reps, 1)
    paired = per_run.pivot_table(index="seed", columns="algo", values="steps")
    paired = paired.dropna()
    out["paired_seeds"] = {int(s): {k: float(v) for k, v in row.items()}
                           for s, row in paired.iterrows()}

    print(f"{args.algo}: eager {args.eager} vs compiled {args.compiled}, "
          f"return threshold {args.threshold}")
    print(f"{'path':<9} {'runs':>4} {'cens':>4} {'steps IQM [95% CI]':>28} "
          f"{'wall s IQM [95% CI]':>26} {'final return IQM [95% CI]':>30}")
    for k in ("eager", "compiled"):
        s = next(r for r in out["steps"] if r["algo"] == k)
        w = next(r for r in out["wall_time"] if r["algo"] == k)
        fr = next(r for r in out["final_return"] if r["algo"] == k)
        print(f"{k:<9} {s['runs']:>4} {s['censored']:>4} "
              f"{s['iqm']:>9.0f} [{s['ci_low']:>6.0f}, {s['ci_high']:>6.0f}]     "
              f"{w['iqm']:>7.0f} [{w['ci_low']:>5.0f}, {w['ci_high']:>5.0f}]     "
              f"{fr['iqm']:>8.2f} [{fr['ci_low']:>6.2f}, {fr['ci_high']:>6.2f}]")
    rs, rw = out["ratio_steps"], out["ratio_wall_time"]
    print(f"compiled / eager steps to threshold {rs['ratio']:.2f} "
          f"[{rs['ci_low']:.2f}, {rs['ci_high']:.2f}], permutation p = "
          f"{out['permutation_p_steps']:.2f}; final return p = "
          f"{out['permutation_p_final_return']:.2f}; wall time {rw['ratio']:.2f} "
          f"[{rw['ci_low']:.2f}, {rw['ci_high']:.2f}]")
    for s, row in out["paired_seeds"].items():
        print(f"  seed {s}: eager {row['eager']:.0f} steps, compiled {row['compiled']:.0f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2, default=float))
    return out


if __name__ == "__main__":
    main()
