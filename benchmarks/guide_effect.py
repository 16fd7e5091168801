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

With ``--by variant`` the runs are grouped by their swept overrides (the seed left out)
instead of by algorithm, over one or more sweeps sharing the cutoff, and each group is
compared with ``--reference``: e.g. the η-cap and θᴱ ablations against the paper
setting (the comparison's Eg-ac runs, group ``egac``)::

    python benchmarks/guide_effect.py runs/learning_efficiency/sweeps/{compare,\\
        ablation_eta_cap,ablation_theta_e} --threshold -8.492 --by variant

A sweep over the cutoff itself takes ``--cutoff own``: each run's steps are counted from
its own ``algo.arc.cutoff_step`` (read from its ``.hydra/config.yaml``), so every value is
measured from where its guide stops::

    python benchmarks/guide_effect.py runs/learning_efficiency/sweeps/{compare,\\
        ablation_cutoff} --threshold -8.492 --by variant --cutoff own

``--json`` writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from egac import analysis, provenance

WINDOWS = (0, 1000, 2000, 3000, 4000, 6000, 10_000, 20_001)


def variant(overrides: str, algo: str) -> str:
    """A run's swept overrides without its seed and algorithm (``algo`` when none is left):
    ``algo.arc.eta_cap=0.5,seed=2`` -> ``algo.arc.eta_cap=0.5``, ``+algo=egac,seed=0`` ->
    ``egac``."""
    parts = [o for o in re.split(r",(?![^\[]*\])", overrides or "")
             if o and not o.startswith(("seed=", "+algo=", "algo="))]
    return ",".join(parts) or algo


def load_sweeps(paths: Sequence[Path]) -> analysis.SweepData:
    """One :class:`analysis.SweepData` over several sweeps (run names prefixed with the
    sweep's directory name when there are several)."""
    parts = [analysis.load(p) for p in paths]
    if len(parts) == 1:
        return parts[0]

    def joined(attr: str) -> pd.DataFrame:
        return pd.concat([getattr(d, attr).assign(run=d.root.name + "/" + getattr(d, attr)["run"])
                          for d in parts], ignore_index=True)

    return analysis.SweepData(parts[0].root.parent, joined("runs"), joined("scalars"),
                              joined("episodes"))


def cutoff_arg(text: str) -> int | str:
    """``--cutoff``: a step (>= 0) or ``own``."""
    if text == "own":
        return text
    try:
        step = int(text)
    except ValueError:
        step = -1
    if step < 0:
        raise argparse.ArgumentTypeError(
            f"must be a step >= 0 or 'own' (each run's algo.arc.cutoff_step), got {text!r}")
    return step


def run_cutoffs(runs: pd.DataFrame) -> dict[str, int]:
    """Each run's ``algo.arc.cutoff_step``, from its ``.hydra/config.yaml``."""
    out: dict[str, int] = {}
    for r in runs.itertuples(index=False):
        cfg = analysis.run_config(r.path)
        step = ((cfg.get("algo") or {}).get("arc") or {}).get("cutoff_step")
        if step is None:
            raise SystemExit(
                f"guide_effect.py: --cutoff own: run {r.run!r} has no algo.arc.cutoff_step "
                f"in {provenance.relative_path(Path(r.path) / '.hydra' / 'config.yaml')} "
                "(not an Eg-ac run?); pass only "
                "Eg-ac sweeps, or give the cutoff as a number (--cutoff 3000)")
        out[r.run] = int(step)
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sweeps", type=Path, nargs="+", metavar="sweep")
    p.add_argument("--threshold", type=float, required=True)
    p.add_argument("--by", choices=("algo", "variant"), default="algo",
                   help="group runs by algorithm or by swept overrides (default: %(default)s)")
    p.add_argument("--reference", default="egac",
                   help="the group the others are compared with (default: %(default)s)")
    p.add_argument("--cutoff", type=cutoff_arg, default=3000,
                   help="Eg-ac's algo.arc.cutoff_step, or 'own': each run's own, for a sweep "
                        "over the cutoff (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=None, help="only seeds 0..S-1")
    p.add_argument("--reps", type=int, default=10_000)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)

    data = load_sweeps(args.sweeps)
    if args.seeds is not None:
        data = analysis.subset(data, data.runs["seed"].astype(int) < args.seeds)
    runs, ep = data.runs, data.episodes
    if args.by == "variant":  # the group label replaces the algorithm name in every table
        label = {r.run: variant(r.overrides, r.algo) for r in runs.itertuples(index=False)}
        runs["algo"], ep["algo"] = runs["run"].map(label), ep["run"].map(label)
    windows = pd.cut(ep["step"], list(WINDOWS), right=False)
    by_window = ep.groupby([windows, "algo"], observed=True)["return"].mean().unstack("algo")

    # Each run's cutoff: the one given, or (own) the run's own algo.arc.cutoff_step.
    cutoff = (pd.Series(run_cutoffs(runs)) if args.cutoff == "own"
              else pd.Series(args.cutoff, index=runs["run"]))
    late = runs[cutoff[runs["run"]].to_numpy() >= runs["total_steps"].to_numpy()]["run"]
    if len(late):
        p.error(f"--cutoff {args.cutoff}: at or past the budget of {', '.join(late)}, so "
                "their guide never stops; give a smaller cutoff or leave those runs out")
    after = analysis.SweepData(root=data.root, runs=runs, scalars=data.scalars.iloc[0:0],
                               episodes=ep[ep["step"] >= ep["run"].map(cutoff)])
    per_run = analysis.steps_to_threshold(after, args.threshold)
    # Steps after the cutoff (the budget too, if censored).
    per_run["steps"] -= per_run["run"].map(cutoff).to_numpy()
    agg = analysis.aggregate(per_run, "steps", reps=args.reps)
    out: dict[str, Any] = {
        "sweeps": [provenance.relative_path(x) for x in args.sweeps], "by": args.by,
        "threshold": args.threshold, "cutoff": args.cutoff,
        "mean_return_by_window": {str(k): v for k, v in by_window.to_dict("index").items()},
        "steps_to_threshold_after_cutoff": agg.to_dict("records"),
    }
    groups = sorted(set(per_run["algo"]))
    if args.reference not in groups:
        if args.by == "variant":  # by algorithm, a sweep without Eg-ac just has no ratios
            p.error(f"--reference {args.reference!r}: no such group; the groups are "
                    f"{', '.join(groups)}")
        groups = []
    for other in (g for g in groups if g != args.reference):
        # algo: Eg-ac / each other algorithm; variant: each value / the reference.
        num, den = ((args.reference, other) if args.by == "algo" else (other, args.reference))
        out[f"ratio_after_cutoff_{num}_{den}"] = analysis.ratio(
            per_run, num, den, "steps", reps=args.reps)

    print(f"mean training-episode return per step window "
          f"({', '.join(map(str, args.sweeps))}):")
    print(by_window.round(2).to_string())
    where = ("each run's own cutoff" if args.cutoff == "own" else f"step {args.cutoff}")
    print(f"\nsteps after {where} until a 4-episode group (of episodes from "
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
