"""Do two sweeps of the same configs learn the same thing? (e.g. with and without
``flush_denormal``, or from two commits).

Reads two sweep directories (any layout :func:`egac.analysis.load` reads) and prints, for
the runs of each:

- per algorithm with at least two runs on each side: steps until a group of 4 episodes
  first averages a return ≥ ``--threshold`` (RESULTS.md's "learned") and the mean return
  of the final 10% of the budget, as the ratio of IQMs A / B with a 95%
  stratified-bootstrap interval, which should contain 1;
- paired by (algorithm, seed): whether the two runs' episode returns are the same bit for
  bit, and if not, the first step at which they part (the first episode whose return
  differs); and whether their final checkpoints hold the same learner state: the weights
  (every tensor outside the optimisers) and the optimiser state, with the largest
  difference between them.

    python benchmarks/compare_sweeps.py A_DIR B_DIR [--labels a,b] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_sweep import THRESHOLD, run_table

from egac import analysis, provenance
from egac.checkpoint import latest_checkpoint, load_checkpoint
from egac.provenance import relative_path


def per_run(root: Path, label: str, threshold: float) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Each run's steps to the threshold, final return, algorithm and directory (as
    ``algo_name`` and ``path``; ``algo`` is the sweep's label, for :func:`analysis.ratio`),
    and the episodes."""
    data = analysis.load(root)
    t = run_table(data, threshold).merge(data.runs[["run", "path"]], on="run").rename(
        columns={"algo": "algo_name"})
    t["path"] = [provenance.ROOT / q if not Path(q).is_absolute() else Path(q)
                 for q in t["path"]]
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
    i = int(same.argmin()) if not same.all() else n  # past the shorter run's end: n
    return int(min(e["step"].iloc[i] for e in (a, b) if i < len(e)))


def _tensors(tree: Any, prefix: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _tensors(v, f"{prefix}/{k}")
    elif isinstance(tree, list | tuple):
        for i, v in enumerate(tree):
            yield from _tensors(v, f"{prefix}/{i}")
    elif isinstance(tree, torch.Tensor):
        yield prefix, tree


def final_state_difference(a: Path, b: Path) -> dict[str, Any] | None:
    """How the learner states of two runs' final checkpoints differ (None: a run has none).
    Tensors under an optimiser (``*_opt``) are Adam's moments and step counts; the rest are
    the weights, online and target."""
    paths = [latest_checkpoint(Path(d) / "checkpoints") for d in (a, b)]
    if None in paths:
        return None
    ta, tb = (dict(_tensors(load_checkpoint(q)["state"]["learner"])) for q in paths)
    differ = [k for k in ta if k not in tb or not torch.equal(ta[k], tb[k])]
    weights = [k for k in differ if "_opt/" not in k]
    gap = max((float((ta[k] - tb[k]).abs().max()) for k in differ
               if k in tb and ta[k].is_floating_point()), default=0.0)
    return {"tensors": len(ta), "differing": len(differ), "differing_weights": weights,
            "max_abs_difference": gap}


def compare(a: Path, b: Path, labels: tuple[str, str], threshold: float) -> dict[str, Any]:
    (ta, ea), (tb, eb) = (per_run(d, lab, threshold) for d, lab in zip((a, b), labels,
                                                                       strict=True))
    ratios: dict[str, Any] = {}
    for algo in sorted(set(ta["algo_name"]) & set(tb["algo_name"])):
        ga, gb = (t[t["algo_name"] == algo] for t in (ta, tb))
        if min(len(ga), len(gb)) >= 2:
            runs = pd.concat([ga, gb], ignore_index=True)
            ratios[algo] = {v: analysis.ratio(runs, labels[0], labels[1], v)
                            for v in ("steps", "final_return")}
    paired = []
    keys = sorted(set(zip(ta["algo_name"], ta["seed"], strict=True))
                  & set(zip(tb["algo_name"], tb["seed"], strict=True)))
    for algo, seed in keys:
        ra, rb = (t[(t["algo_name"] == algo) & (t["seed"] == seed)].iloc[0] for t in (ta, tb))
        paired.append({
            "algo": algo, "seed": int(seed),
            "parts_at_step": first_difference(ea[ea["run"] == ra["run"]],
                                              eb[eb["run"] == rb["run"]]),
            "final_state": final_state_difference(ra["path"], rb["path"])})
    return {"a": relative_path(a), "b": relative_path(b), "labels": list(labels),
            "threshold": threshold, "ratio": ratios, "paired": paired,
            "per_run": pd.concat([ta, tb], ignore_index=True).drop(columns="path")
            .to_dict("records")}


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
    out.update(command="python benchmarks/compare_sweeps.py " + shlex.join(sys.argv[1:]),
               machine=provenance.machine_summary(), code=provenance.code_version(),
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    for algo, rs in out["ratio"].items():
        for v, r in rs.items():
            print(f"{algo} {v}: {labels[0]} / {labels[1]} = {r['ratio']:.3f} "
                  f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}] (95% stratified bootstrap, "
                  f"{r['runs_numerator']} + {r['runs_denominator']} runs)")
    for q in out["paired"]:
        st = q["final_state"]
        state = ("no final checkpoint" if st is None else
                 f"final state: {st['differing']} of {st['tensors']} tensors differ "
                 f"({len(st['differing_weights'])} weights), max |diff| "
                 f"{st['max_abs_difference']:.3g}")
        parts = q["parts_at_step"]
        print(f"  {q['algo']} seed {q['seed']}: "
              + ("episodes the same bit for bit" if parts is None else f"parts at step {parts}")
              + f"; {state}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
