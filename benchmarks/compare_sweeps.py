"""Do two sweeps of the same configs learn the same thing? (e.g. with and without
``flush_denormal``, or from two commits).

Reads two sweep directories (any layout :func:`egac.analysis.load` reads) and prints, for
the runs of each:

- steps until a group of 4 episodes first averages a return ≥ ``--threshold``
  (RESULTS.md's "learned") and the mean return of the final 10% of the budget, as the
  ratio of IQMs A / B with a 95% stratified-bootstrap interval, which should contain 1;
- paired by seed: whether the two runs' episode returns are the same bit for bit, and if
  not, the first step at which they part (the first episode whose return differs).

    python benchmarks/compare_sweeps.py A_DIR B_DIR [--labels a,b] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_sweep import THRESHOLD

from egac import analysis
from egac.provenance import relative_path


def per_run(root: Path, label: str, threshold: float) -> tuple[pd.DataFrame, pd.DataFrame]:
    data = analysis.load(root)
    t = analysis.steps_to_threshold(data, threshold).merge(
        analysis.final_returns(data)[["run", "final_return"]], on="run")
    return t.assign(algo=label), data.episodes


def first_difference(a: pd.DataFrame, b: pd.DataFrame) -> int | None:
    """The step at which the first episode whose (env, step, return) differs ends, or
    None where the two runs' episodes are the same."""
    cols = ["env", "step", "return"]
    a, b = (e.sort_values(["step", "env"])[cols].reset_index(drop=True) for e in (a, b))
    n = min(len(a), len(b))
    same = (a.iloc[:n].to_numpy() == b.iloc[:n].to_numpy()).all(axis=1)
    if same.all() and len(a) == len(b):
        return None
    i = int(same.argmin()) if not same.all() else n
    return int(min(a["step"].iloc[i] if i < len(a) else 1 << 62,
                   b["step"].iloc[i] if i < len(b) else 1 << 62))


def compare(a: Path, b: Path, labels: tuple[str, str], threshold: float) -> dict[str, Any]:
    (ta, ea), (tb, eb) = (per_run(d, lab, threshold) for d, lab in zip((a, b), labels,
                                                                       strict=True))
    runs = pd.concat([ta, tb], ignore_index=True)
    ratios = {v: analysis.ratio(runs, labels[0], labels[1], v)
              for v in ("steps", "final_return")}
    paired = []
    for seed in sorted(set(ta["seed"]) & set(tb["seed"])):
        ra, rb = (t.loc[t["seed"] == seed, "run"].iloc[0] for t in (ta, tb))
        paired.append({"seed": int(seed), "parts_at_step": first_difference(
            ea[ea["run"] == ra], eb[eb["run"] == rb])})
    return {"a": relative_path(a), "b": relative_path(b), "labels": list(labels),
            "threshold": threshold, "ratio": ratios, "paired": paired,
            "per_run": runs.to_dict("records")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--labels", default="a,b", help="two names, for the table")
    p.add_argument("--threshold", type=float, default=THRESHOLD)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    labels = tuple(args.labels.split(","))
    if len(labels) != 2 or labels[0] == labels[1]:
        raise SystemExit(f"--labels: two different names, got {args.labels!r}")
    out = compare(args.a, args.b, labels, args.threshold)  # type: ignore[arg-type]
    out["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for v, r in out["ratio"].items():
        print(f"{v}: {labels[0]} / {labels[1]} = {r['ratio']:.3f} "
              f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}] (95% stratified bootstrap, "
              f"{r['runs_numerator']} + {r['runs_denominator']} runs)")
    same = [q["seed"] for q in out["paired"] if q["parts_at_step"] is None]
    parts = sorted(q["parts_at_step"] for q in out["paired"] if q["parts_at_step"] is not None)
    print(f"paired by seed: {len(same)} of {len(out['paired'])} runs the same bit for bit"
          + (f"; the others part at steps {parts}" if parts else ""))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
