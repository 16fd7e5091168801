"""Adam's bias corrections inlined into every loop vs realized once (``egac::realized``).

Same-process A/B of the compiled update: two learners built alike (same seeds), one whose
update was traced with :func:`egac.algos.functional.realized` replaced by the identity
(what the code did before: Inductor inlines the float64 ``std::pow`` of the step count into
every vector of every Adam loop), one with it (the value computed once). The two are timed
in alternating chunks, so the machine's drift falls on both alike, and their parameters
are compared after the same updates: the change must leave every bit as it was.

Dynamo guards on the module global, so each learner keeps the graph it was traced with as
long as the global is set back before each of its calls (two cache entries of one code
object).

    python benchmarks/ab_realized.py --specs egac:fp32:0,egac:bf16:16 --json out.json

``K = 0`` is the solo learner; ``K >= 1`` a population of K (seeds 0 … K − 1, ``impl=bmm``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_population import update_setup

import egac.algos.functional as functional
from egac import provenance

REALIZED = functional.realized


def _identity(x: torch.Tensor) -> torch.Tensor:
    return x


def use(arm: str) -> None:
    """Set the op the next traced or called update sees: ``inlined`` or ``realized``."""
    op = _identity if arm == "inlined" else REALIZED
    functional.realized = op  # type: ignore[assignment]  # bias_corrections reads it


def measure(algo: str, precision: str, k: int, rounds: int, updates: int) -> dict[str, Any]:
    make, batch, params = update_setup(algo, precision, k, torch.device("cpu"))
    arms = ("inlined", "realized")
    learners: dict[str, Any] = {}
    for arm in arms:
        use(arm)
        learners[arm] = make()
    for _ in range(23):  # Eg-ac in its guided phase (global step 0), as bench_population
        for arm in arms:
            use(arm)
            learners[arm].update(batch, 0)
    diff = max((a - b).abs().max().item()
               for a, b in zip(params(learners["inlined"]), params(learners["realized"]),
                               strict=True))
    ms: dict[str, list[float]] = {arm: [] for arm in arms}
    for _ in range(rounds):
        for arm in arms:
            use(arm)
            t = time.perf_counter()
            for _ in range(updates):
                learners[arm].update(batch, 0)
            ms[arm].append(1e3 * (time.perf_counter() - t) / updates / max(k, 1))
    use("realized")
    med = {arm: statistics.median(v) for arm, v in ms.items()}
    return {"algo": algo, "precision": precision, "K": k,
            "max_abs_param_diff_after_23_updates": diff,
            "inlined_ms_per_member": med["inlined"], "realized_ms_per_member": med["realized"],
            "speedup": med["inlined"] / med["realized"],
            "rounds_inlined_ms": ms["inlined"], "rounds_realized_ms": ms["realized"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--specs", default="egac:fp32:0,egac:bf16:16",
                   help="algo:precision:K, comma-separated (K = 0: the solo learner)")
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--updates", type=int, default=40, help="updates per timed chunk")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    meta = {"command": "python benchmarks/ab_realized.py " + " ".join(sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit,
            "machine": provenance.machine_summary(), "torch": torch.__version__,
            "threads": args.threads}
    print("| algo | prec | K | inlined ms/member | realized ms/member | speed-up "
          "| max param diff |\n|---|---|---:|---:|---:|---:|---:|")
    records = []
    for spec in args.specs.split(","):
        algo, precision, k = spec.split(":")
        rec = measure(algo, precision, int(k), args.rounds, args.updates)
        records.append(rec)
        print(f"| {algo} | {precision} | {k} | {rec['inlined_ms_per_member']:.2f} "
              f"| {rec['realized_ms_per_member']:.2f} | {rec['speedup']:.3f} "
              f"| {rec['max_abs_param_diff_after_23_updates']:.1e} |", flush=True)
        if args.json:
            args.json.write_text(json.dumps({"meta": meta, "records": records}, indent=1))


if __name__ == "__main__":
    main()
