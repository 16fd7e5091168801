"""Per-member update time of a population (egac/population/learner.py) at the paper's
network sizes: DDPG, batch 100, one thread, K = 1, 4, 16, each way of batching (``vmap``
of the member's update, ``bmm`` over stacked weights), against the solo learner's update.

    python benchmarks/bench_population.py [--ks 1 4 16] [--updates 20] [--compile] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import torch

from egac.algos.ddpg import DDPG
from egac.buffer import Batch
from egac.compose import compose_config
from egac.population.learner import IMPLS, PopulationLearner


def _batch(k: int | None, b: int, gen: torch.Generator) -> Batch:
    lead = (b,) if k is None else (k, b)
    obs = 0.1 * torch.randn(*lead, 9, generator=gen)
    return Batch(obs, 0.05 * torch.rand(*lead, 3, generator=gen), -torch.rand(*lead, generator=gen),
                 obs + 0.01 * torch.randn(*lead, 9, generator=gen),
                 (torch.rand(*lead, generator=gen) < 0.05).float())


def _ms_per_update(update, batch: Batch, updates: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        update(batch, 10**6)
    t0 = time.perf_counter()
    for _ in range(updates):
        update(batch, 10**6)
    return (time.perf_counter() - t0) / updates * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ks", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--compile", action="store_true", help="torch.compile the updates")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args()
    torch.set_num_threads(1)
    cfg = compose_config(["+algo=ddpg", "device=cpu", f"algo.compile={args.compile}"])
    gen = torch.Generator().manual_seed(0)
    solo = DDPG(9, 3, 0.05, cfg.algo, "cpu", 0)
    rows = [{"impl": "solo", "K": 1, "ms_per_member":
             _ms_per_update(solo.update, _batch(None, cfg.algo.batch_size, gen), args.updates)}]
    for k in args.ks:
        cfgs = [dataclasses.replace(cfg, seed=s) for s in range(k)]
        batch = _batch(k, cfg.algo.batch_size, gen)
        for impl in IMPLS:
            pop = PopulationLearner(cfgs, 9, 3, 0.05, torch.device("cpu"), impl)
            ms = _ms_per_update(pop.update, batch, args.updates)
            rows.append({"impl": impl, "K": k, "ms_per_member": ms / k})
    for r in rows:
        r.update(compiled=args.compile, threads=1, torch=torch.__version__)
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"{'impl':>6} {'K':>4} {'ms/member':>10}  (DDPG, paper sizes, batch 100, 1 thread, "
          f"compile={args.compile})")
    for r in rows:
        print(f"{r['impl']:>6} {r['K']:>4} {r['ms_per_member']:>10.2f}")


if __name__ == "__main__":
    main()
