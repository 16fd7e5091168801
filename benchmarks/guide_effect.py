"""How much of Eg-ac's head start is the guide acting, and how much is the actor learning?

The paper's learning-speed measure (Fig. 7, and ``learning_efficiency.py``'s steps to the
threshold) reads the training episodes' returns. Before ``algo.arc.cutoff_step`` Eg-ac's
executed actions are blends with the encourager, so those returns credit the PD guide as
well as the actor — even during the warm-up, when the "actor" is uniform noise. This
script splits the training episodes of a comparison sweep into step windows and prints,
per algorithm, the mean episode return in each window, and the steps to the threshold
counting only episodes that start at or after the cutoff (when every algorithm acts with
its own policy alone), as steps after the cutoff: IQM over runs with a 95%
stratified-bootstrap interval.

    python benchmarks/guide_effect.py runs/learning_efficiency/sweeps/compare \\
        --threshold -8.492 --seeds 5

``--json`` writes the numbers.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from egac import analysis

WINDOWS = (0, 1000, 2000, 3000, 4000, 6000, 10_000, 20_001)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sweep", type=Path)
    p.add_argument("--threshold", type=float, required=True)
    p.add_argument("--cutoff", type=int, default=3000, help="Eg-ac's algo.arc.cutoff_step")
    p.add_argument("--seeds", type=int, default=None, help="only seeds 0..S-1")
    p.add_argument("--reps", type=int, default=10_000)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)

    data = analysis.load(args.sweep)
    runs, ep = data.runs, data.episodes
    if args.seeds is not None:
        runs = runs[runs["seed"].astype(int) < args.seeds]
        ep = ep[ep["run"].isin(set(runs["run"]))]
    windows = pd.cut(ep["step"], list(WINDOWS), right=False)
    by_window = ep.groupby([windows, "algo"], observed=True)["return"].mean().unstack("algo")

    after = analysis.SweepData(root=data.root, runs=runs, scalars=data.scalars.iloc[0:0],
                               episodes=ep[ep["step"] >= args.cutoff])
    per_run = analysis.steps_to_threshold(after, args.threshold)
    per_run["steps"] -= args.cutoff  # steps after the cutoff (the budget too, if censored)
    agg = analysis.aggregate(per_run, "steps", reps=args.reps)
    out: dict[str, Any] = {
        "sweep": str(args.sweep), "threshold": args.threshold, "cutoff": args.cutoff,
        "mean_return_by_window": {str(k): v for k, v in by_window.to_dict("index").items()},
        "steps_to_threshold_after_cutoff": agg.to_dict("records"),
    }
    algos = [a for a in ("egac", "ddpg", "sac") if a in set(per_run["algo"])]
    for other in (a for a in algos if a != "egac"):
        if "egac" in algos:
            out[f"ratio_after_cutoff_egac_{other}"] = analysis.ratio(
                per_run, "egac", other, "steps", reps=args.reps)

    print(f"mean training-episode return per step window ({args.sweep}):")
    print(by_window.round(2).to_string())
    print(f"\nsteps after step {args.cutoff} until a 4-episode group (of episodes from "
          f"then on) averages >= {args.threshold} (IQM [95% CI], censored at the budget):")
    for r in out["steps_to_threshold_after_cutoff"]:
        print(f"  {r['algo']:<5} {r['runs']} runs: {r['iqm']:.0f} [{r['ci_low']:.0f}, "
              f"{r['ci_high']:.0f}], censored {r['censored']}")
    for k, r in out.items():
        if k.startswith("ratio_after_cutoff"):
            extra = r["ratio"] - 1.0
            print(f"  {k}: {r['ratio']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}] "
                  f"({extra:+.1%})")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2, default=float))
    return out


if __name__ == "__main__":
    main()
