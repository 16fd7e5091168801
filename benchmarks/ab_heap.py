"""A/B of ``retain_heap`` (egac/heap.py): the compiled update with glibc's default malloc
thresholds against the retained heap, each arm in its own interpreter (the setting is the
process's and cannot be undone), the arms alternating.

For every spec ``algo:precision:K`` (K = 0: the solo learner) and every round, one child
process per arm builds the learner (benchmarks/bench_population.py's configs and batch:
the paper's networks, batch 100), runs ``--warmup`` updates (the compile among them),
then ``--chunks`` timed chunks of ``--updates`` updates, and reports the median chunk's ms
per member, the minor page faults per update over the timed chunks (``getrusage``) and a
digest of every parameter after all its updates. Both arms run the same updates on the
same batch, so equal digests mean the same bits. Prints a table; ``--json`` writes it.

    python benchmarks/ab_heap.py --specs egac:bf16:16,egac:fp32:16,egac:bf16:64 --rounds 3
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import statistics
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from egac import profiling, provenance

ROOT = Path(__file__).resolve().parent.parent


def child(spec: dict[str, Any]) -> dict[str, Any]:
    """One arm of one round, in this interpreter (module doc)."""
    import torch

    from egac import heap

    if spec["retain"]:
        heap.retain()
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_population import update_setup

    algo, precision, k = spec["spec"].split(":")
    k = int(k)
    make, batch, params = update_setup(algo, precision, k, torch.device("cpu"))
    learner = make()
    for _ in range(spec["warmup"]):
        learner.update(batch, 0)
    times = []
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(spec["chunks"]):
        t = time.perf_counter()
        for _ in range(spec["updates"]):
            learner.update(batch, 0)
        times.append((time.perf_counter() - t) / spec["updates"] / max(k, 1) * 1e3)
    faults = ((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
              / (spec["updates"] * spec["chunks"]))
    digest = hashlib.sha256(b"".join(p.detach().contiguous().numpy().tobytes()
                                     for p in params(learner))).hexdigest()[:16]
    return {"ms_per_member": statistics.median(times), "faults_per_update": faults,
            "digest": digest, "retained": heap.retained()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--specs", default="egac:bf16:16,egac:fp32:16")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--updates", type=int, default=20)
    ap.add_argument("--chunks", type=int, default=3)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--timeout", type=float, default=1800, help="per child, seconds")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        profiling.print_record(child(json.loads(args.worker)))
        return
    rows = []
    print(f"{'spec':<16} {'default ms':>10} {'retained ms':>11} {'speed-up':>8} "
          f"{'faults (default)':>16} {'faults (retained)':>17} {'same bits':>9}")
    for spec in args.specs.split(","):
        arms: dict[bool, list[dict]] = {False: [], True: []}
        for _ in range(args.rounds):
            for retain in (False, True):
                arm = {"spec": spec, "retain": retain, "warmup": args.warmup,
                       "updates": args.updates, "chunks": args.chunks}
                rec = profiling.run_isolated(__file__, arm, args.timeout, arm)
                if "error" in rec:
                    raise SystemExit(f"{spec} (retain={retain}): {rec['error']}")
                arms[retain].append(rec)
        med = {r: statistics.median(x["ms_per_member"] for x in arms[r]) for r in arms}
        flt = {r: statistics.median(x["faults_per_update"] for x in arms[r]) for r in arms}
        same = len({x["digest"] for r in arms for x in arms[r]}) == 1
        row = {"spec": spec, "default_ms_per_member": med[False],
               "retained_ms_per_member": med[True], "speedup": med[False] / med[True],
               "default_faults_per_update": flt[False],
               "retained_faults_per_update": flt[True], "same_bits": same,
               "rounds": {"default": arms[False], "retained": arms[True]}}
        rows.append(row)
        print(f"{spec:<16} {med[False]:>10.2f} {med[True]:>11.2f} {row['speedup']:>7.2f}x "
              f"{flt[False]:>16.0f} {flt[True]:>17.0f} {same!s:>9}", flush=True)
    if args.json:
        import torch

        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=ROOT).stdout.strip()
        record = {"date": datetime.now(UTC).isoformat(timespec="seconds"), "commit": commit,
                  "machine": provenance.machine_summary(),
                  "torch": torch.__version__,
                  "command": "python benchmarks/ab_heap.py " + " ".join(sys.argv[1:]),
                  "rows": rows}
        args.json.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
