"""Population throughput against its floor (issue 12): member-steps/s of the population
loop and the per-member update time, for K members at the paper's network sizes.

For each learner and K, in a fresh interpreter:

- ``update ms/member``: one batched update of all K members (egac/population/learner.py,
  warm, median over chunks), divided by K. Eg-ac is timed in its guided phase (the actor
  loss through the blend, before ``cutoff_step``).
- ``floor ms/member``: the update's matrix products (:func:`egac.flops.update_gemms`) at
  the rate of a batched product measured in the same process — ``torch.bmm`` of
  (K, batch, 256) × (K, 256, 256) in the update's precision — plus the optimiser's memory
  traffic (Adam reads p, g, m, v and writes p, m, v; the Polyak step reads θ', θ and
  writes θ'; the gradient is written once: 44 bytes per float32 parameter) at the
  bandwidth of an in-place ``lerp_`` over 64 MB measured in the same process. TD3's timed
  updates take the actor step (its products, the actor's Adam, the Polyak steps) on
  every ``policy_delay``-th update only, and its floor counts them so.
- ``cold bmm GFLOP/s`` and ``× cold floor``: the same product, its operands drawn in turn
  from 256 MB of them, so that each product reads them from memory as the update's do (an
  update touches every weight of K members several times between reuses); the floor with
  the products at that rate. The issue's goal is against the floor above; this one says
  how much of the gap is the operands' trip from memory.
- ``member-steps/s``: the population's training loop (act, env step, buffer, one update
  per member per env step) in steady state, K × env steps per second; with
  ``--side-by-side N``, N such populations run at once in their own processes (as
  ``hydra.launcher.processes=N`` trains them) and the row sums their member-steps/s
  (``procs`` N; the update columns are their means).

Each interpreter allocates as training does, with ``retain_heap`` (egac/heap.py: freed
blocks kept for reuse, where the C library is glibc); ``--glibc-default-heap`` leaves
glibc's thresholds as they are (every population update then faults its buffers' pages
in afresh: the numbers before 2026-12-21).

    python benchmarks/bench_population.py [--algos ddpg,sac,egac] [--ks 1 4 16 64]
        [--compile] [--precisions fp32,bf16] [--threads 1] [--side-by-side 1]
        [--device cpu|cuda] [--glibc-default-heap] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import torch

from egac import heap, profiling, provenance
from egac.buffer import Batch
from egac.compose import compose_config
from egac.config import make_learner
from egac.flops import critic_layers, gemm_flops, update_gemms
from egac.population.sac import make_population_learner
from egac.population.trainer import PopulationTrainer

OBS, ACT = 9, 3
ADAM_BYTES, POLYAK_BYTES = 32, 12
"""Bytes moved per float32 parameter by one Adam step (p, g, m, v read, p, m, v written,
g written once by its product) and by one Polyak step (θ', θ read, θ' written)."""
ADAM_POLYAK_BYTES = ADAM_BYTES + POLYAK_BYTES
"""Both, per update (module doc)."""


def _overrides(spec: dict[str, Any]) -> list[str]:
    out = [f"+algo={spec['algo']}", f"device={spec.get('device', 'cpu')}",
           f"algo.compile={spec['compile']}",
           "train.progress_bar=false", "train.final_eval_episodes=0",
           "train.checkpoint_interval=0", *spec.get("overrides", [])]
    if spec.get("precision", "fp32") != "fp32":
        out.append(f"algo.precision={spec['precision']}")
    return out


def _batch(k: int, b: int, gen: torch.Generator, device: torch.device) -> Batch:
    obs = 0.1 * torch.randn(k, b, OBS, generator=gen)
    batch = Batch(obs, 0.05 * torch.rand(k, b, ACT, generator=gen),
                  -torch.rand(k, b, generator=gen),
                  obs + 0.01 * torch.randn(k, b, OBS, generator=gen),
                  (torch.rand(k, b, generator=gen) < 0.05).float())
    return Batch(*(getattr(batch, f.name).to(device) for f in dataclasses.fields(batch)))


def update_setup(algo: str, precision: str, k: int, device: torch.device
                 ) -> tuple[Callable[[], Any], Batch, Callable[[Any], list[torch.Tensor]]]:
    """What an A/B of one compiled update needs (benchmarks/ab_realized.py, ab_heap.py):
    a maker of the learner (K = 0: the solo learner of seed 0; else a population of seeds
    0 … K-1, bmm), the fixed batch it updates on (:func:`_batch`; the solo learner's is
    member 0's rows) and the list of its trained parameters."""
    cfg = compose_config(_overrides({"algo": algo, "compile": True, "precision": precision}))
    stacked = _batch(max(k, 1), cfg.algo.batch_size, torch.Generator().manual_seed(0), device)
    if k == 0:
        def make() -> Any:
            return make_learner(cfg.algo, OBS, ACT, cfg.env.action_bound, device, 0)
        batch = Batch(*(getattr(stacked, f.name)[0] for f in dataclasses.fields(stacked)))

        def params(learner: Any) -> list[torch.Tensor]:
            base = getattr(learner, "base", learner)
            return [p for net in base.networks.values() for p in net.parameters()]
        return make, batch, params
    cfgs = [dataclasses.replace(cfg, seed=s) for s in range(k)]

    def make_population() -> Any:
        return make_population_learner(cfgs, OBS, ACT, cfg.env.action_bound, device, "bmm")

    def stacked_params(learner: Any) -> list[torch.Tensor]:
        return [p for ps in learner.params.values() for p in ps]
    return make_population, stacked, stacked_params


def synced(f: Any, device: torch.device) -> Any:
    """``f``, then a device synchronisation on CUDA, so that wall times mean work done."""
    if device.type != "cuda":
        return f

    def g() -> None:
        f()
        torch.cuda.synchronize(device)
    return g


COLD_BYTES = 256 * 2**20
"""Operands a cold product cycles through: past this CPU's caches (and a GPU's L2)."""


def bmm_rate(k: int, batch: int, dtype: torch.dtype, width: int = 256,
             device: torch.device | str = "cpu", cold: bool = False) -> float:
    """GFLOP/s of (k, batch, width) × (k, width, width) products (the update's shape);
    ``cold``: each product on the next of as many operand pairs as fill
    :data:`COLD_BYTES`, so they come from memory rather than from the caches."""
    device = torch.device(device)
    pair_bytes = k * (batch + width) * width * torch.finfo(dtype).bits // 8
    n = max(1, COLD_BYTES // pair_bytes) if cold else 1
    xs = [torch.randn(k, batch, width, device=device).to(dtype) for _ in range(n)]
    ws = [torch.randn(k, width, width, device=device).to(dtype) for _ in range(n)]
    turn = itertools.count()

    def product() -> None:
        i = next(turn) % n
        torch.bmm(xs[i], ws[i])
    s = profiling.median_chunks(synced(product, device), max(10, 200 // k), 5)
    return 2 * k * batch * width * width / s / 1e9


def bandwidth(device: torch.device | str = "cpu") -> float:
    """GB/s of an in-place ``lerp_`` over 64 MB float32 tensors (reads 2, writes 1)."""
    device = torch.device(device)
    a, b = (torch.randn(16 * 2**20, device=device) for _ in range(2))
    s = profiling.median_chunks(synced(lambda: a.lerp_(b, 0.5), device), 5, 5)
    return 3 * a.numel() * 4 / s / 1e9


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    torch.set_num_threads(spec["threads"])
    retained = heap.apply_retain_heap(None) if spec.get("retain_heap", True) else False
    k, algo = spec["K"], spec["algo"]
    cfg = compose_config(_overrides(spec))
    a = cfg.algo
    cfgs = [dataclasses.replace(cfg, seed=s) for s in range(k)]
    rec: dict[str, Any] = {**spec, "torch": torch.__version__, "threads": spec["threads"],
                           "processes": 1, "retain_heap": retained}

    # -- the update alone
    device = torch.device(spec.get("device", "cpu"))
    learner = make_population_learner(cfgs, OBS, ACT, cfg.env.action_bound, device,
                                      spec["impl"])
    batch = _batch(k, a.batch_size, torch.Generator().manual_seed(0), device)
    step = 0  # Eg-ac's guided phase: the actor loss through the blend
    t0 = time.perf_counter()
    synced(lambda: learner.update(batch, step), device)()
    rec["first_update_s"] = time.perf_counter() - t0
    rec["update_ms_per_member"] = 1e3 * profiling.median_chunks(
        synced(lambda: learner.update(batch, step), device), spec["updates"], 5) / k

    # -- its floor, from rates measured here
    critic = critic_layers(OBS, ACT, a.critic_state_hidden, a.critic_action_hidden,
                           a.critic_joint_hidden)
    gemms = [update_gemms(algo, OBS, ACT, a.actor_hidden, critic, a.batch_size, step)
             for step in (True, False)]
    # TD3: the timed updates take the actor step on every policy_delay-th one only.
    delay = a.policy_delay if algo == "td3" else 1
    flops = (gemm_flops(gemms[0]) + (delay - 1) * gemm_flops(gemms[1])) / delay
    dtype = torch.bfloat16 if spec.get("precision") == "bf16" else torch.float32
    rate = bmm_rate(k, a.batch_size, dtype, device=device)
    cold = bmm_rate(k, a.batch_size, dtype, device=device, cold=True)
    gbps = bandwidth(device)
    # Every trained tensor (SAC: log α too), one member's row of each stack.
    n_params = sum(p[0].numel() for ps in learner.params.values() for p in ps)
    # Bytes per update: the critic's Adam on every update; the other groups' Adam and the
    # Polyak steps on every delay-th (TD3's actor-step updates; delay 1: 44 per parameter).
    n_critic = sum(p[0].numel() for p in learner.params["critic"])
    opt_bytes = (ADAM_BYTES * (n_critic + (n_params - n_critic) / delay)
                 + POLYAK_BYTES * n_params / delay)
    rec.update(update_gflop=flops / 1e9, bmm_gflops=rate, bmm_cold_gflops=cold,
               bandwidth_gbps=gbps,
               params_per_member=n_params,
               product_floor_ms=1e3 * flops / (rate * 1e9),
               policy_delay=delay, optimiser_floor_ms=1e3 * opt_bytes / (gbps * 1e9))
    rec["floor_ms_per_member"] = rec["product_floor_ms"] + rec["optimiser_floor_ms"]
    rec["x_floor"] = rec["update_ms_per_member"] / rec["floor_ms_per_member"]
    rec["cold_floor_ms_per_member"] = 1e3 * flops / (cold * 1e9) + rec["optimiser_floor_ms"]
    rec["x_cold_floor"] = rec["update_ms_per_member"] / rec["cold_floor_ms_per_member"]

    # -- the whole loop in steady state
    warm, timed = spec["loop_warmup"], spec["loop_steps"]
    loop = [dataclasses.replace(c, train=dataclasses.replace(
        c.train, total_steps=a.learning_starts + warm + timed, log_interval=10**9))
        for c in cfgs]
    with tempfile.TemporaryDirectory() as d:
        trainer = PopulationTrainer(loop, [Path(d, str(i)) for i in range(k)], spec["impl"])
        timers = {name: profiling.Timer(obj, attr) for name, obj, attr in (
            ("act", trainer.learner, "act"), ("update", trainer.learner, "update"),
            ("sample", trainer.buffer, "sample"), ("buffer_add", trainer.buffer, "add"))}
        step_timer = profiling.Timer(trainer.env, "step")
        trainer.train()
        n = k * cfg.env.num_envs
        first = (a.learning_starts + warm) // cfg.env.num_envs
        ss = profiling.steady_state(timers, step_timer, n, first, 5)
    rec["member_steps_per_s"] = ss["steps_per_s"]
    rec.update({f"loop_{key}": v for key, v in ss.items() if key.endswith("_ms")})
    return rec


def side_by_side(records: list[dict[str, Any]]) -> dict[str, Any]:
    """One row for populations measured at once in their own processes: member-steps/s
    summed (each one's kept), the other timings averaged; an error if any has one."""
    errors = [r["error"] for r in records if "error" in r]
    if errors:
        return {**records[0], "processes": len(records), "error": "; ".join(errors)}
    out: dict[str, Any] = {**records[0], "processes": len(records)}
    for key, v in records[0].items():
        if isinstance(v, float):
            out[key] = statistics.fmean(r[key] for r in records)
    out["member_steps_per_s_each"] = [r["member_steps_per_s"] for r in records]
    out["member_steps_per_s"] = sum(out["member_steps_per_s_each"])
    return out


HEAD = (("algo", "algo", "s"), ("K", "K", "d"), ("processes", "procs", "d"),
        ("threads", "threads", "d"), ("impl", "impl", "s"),
        ("precision", "prec", "s"), ("compile", "compiled", "s"),
        ("member_steps_per_s", "member-steps/s", ".1f"),
        ("update_ms_per_member", "update ms/member", ".2f"),
        ("floor_ms_per_member", "floor ms/member", ".2f"), ("x_floor", "× floor", ".2f"),
        ("product_floor_ms", "products", ".2f"), ("optimiser_floor_ms", "optimiser", ".2f"),
        ("bmm_gflops", "bmm GFLOP/s", ".0f"), ("bmm_cold_gflops", "cold bmm GFLOP/s", ".0f"),
        ("x_cold_floor", "× cold floor", ".2f"), ("loop_act_ms", "act ms/member-step", ".3f"))


def table(records: list[dict[str, Any]]) -> str:
    lines = ["| " + " | ".join(h for _, h, _ in HEAD) + " |",
             "|" + "---|" * len(HEAD)]
    for r in records:
        if "error" in r:
            lines.append(f"| {r['algo']} | {r['K']} | error: {r['error']} |")
            continue
        cells = [format(r[key], f) if isinstance(r.get(key), int | float) and f != "s"
                 else str(r.get(key)) for key, _, f in HEAD]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default="ddpg,sac,egac", help="of ddpg, egac, td3, sac")
    p.add_argument("--ks", type=int, nargs="+", default=[1, 4, 16, 64])
    p.add_argument("--impls", default="bmm")
    p.add_argument("--precisions", default="fp32")
    p.add_argument("--compile", action="store_true", help="torch.compile the updates")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--side-by-side", type=int, default=1, metavar="N",
                   help="run N copies of each population at once, one process each")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--updates", type=int, default=10, help="updates per timed chunk")
    p.add_argument("--loop-warmup", type=int, default=50)
    p.add_argument("--loop-steps", type=int, default=100)
    p.add_argument("--timeout", type=float, default=1800)
    p.add_argument("--glibc-default-heap", action="store_true",
                   help="leave glibc's malloc thresholds as they are (no retain_heap)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker is not None:
        spec = json.loads(args.worker)
        profiling.print_record(profiling.run_here(measure, spec, dict(spec)))
        return
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    meta = {"command": "python benchmarks/bench_population.py " + " ".join(sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit,
            "machine": provenance.machine_summary(),
            "torch": torch.__version__}
    records = []
    for algo in args.algos.split(","):
        for precision in args.precisions.split(","):
            for impl in args.impls.split(","):
                for k in args.ks:
                    spec = {"algo": algo, "K": k, "impl": impl, "precision": precision,
                            "compile": args.compile, "threads": args.threads,
                            "device": args.device,
                            "retain_heap": not args.glibc_default_heap,
                            "updates": args.updates, "loop_warmup": args.loop_warmup,
                            "loop_steps": args.loop_steps}
                    with ThreadPoolExecutor(args.side_by_side) as pool:
                        recs = list(pool.map(
                            lambda s: profiling.run_isolated(__file__, s, args.timeout, dict(s)),
                            [spec] * args.side_by_side))
                    rec = side_by_side(recs)
                    records.append(rec)
                    print(table([rec]).splitlines()[-1], flush=True)
    print(table(records))
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "records": records}, indent=1))
    med = [r["x_floor"] for r in records if "x_floor" in r and r["K"] == 16]
    if med:
        print(f"× floor at K = 16: median {statistics.median(med):.2f}")


if __name__ == "__main__":
    main()
