"""Training throughput of egac's DDPG, TD3, SAC and Eg-ac against Stable-Baselines3's, same run.

Every contender trains on the ARA task at the paper's settings (batch 100, one gradient
update per env step, learning_starts 100, Adam lr 1e-3, γ 0.99, τ 0.005, 3 × 256 actor):
egac through the real :class:`egac.trainer.Trainer` (configs composed by Hydra from
``conf/``, as ``python -m egac.train`` composes them), SB3's ``DDPG`` / ``TD3`` / ``SAC`` on egac's
gymnasium adapter (``gymnasium.make("egac/ARA-v0")``, the same env config) with
``net_arch=[256, 256, 256]`` and the same hyper-parameters. Prints a table; ``--json`` /
``--csv`` write one record per configuration.

    python benchmarks/bench_train.py                                 # the full comparison
    python benchmarks/bench_train.py --libraries egac --algos ddpg --variants paper,sb3net
    python benchmarks/bench_train.py --num-envs 1,8 --utd 1,0.25 --libraries egac
    python benchmarks/bench_train.py --threshold-pairs 1:1,4:1,4:0.25 --threshold-algos ddpg
    python benchmarks/bench_train.py --set env.substeps=5           # any egac override
    python benchmarks/bench_train.py --libraries egac --algos ddpg --precision fp32,bf16

Network shapes. egac's critic is split as in the paper's Fig. 5 (state 9-256-256 and
action 3-256-256 branches, joined by 512-256-1), about twice the FLOPs of SB3's flat
12-256-256-256-1 critic, and the paper's DDPG / Eg-ac use dropout 0.5. ``--variants`` picks
what egac runs: ``paper`` (egac's critic, dropout 0.5 for DDPG and Eg-ac), ``nodrop`` (dropout 0)
and ``sb3net`` (SB3's flat critic, dropout 0, unbounded Q: the same networks and FLOPs as
SB3); everything else is egac's defaults. The ``actor`` / ``critic`` / ``drop`` columns
spell out each row's shapes.

How it measures:

- Each configuration runs in a fresh interpreter (``--no-isolate``: in this one) with
  ``--threads`` torch threads (default 1; on shared cores more threads spin-wait).
- A run is ``learning_starts`` warm-up steps, ``--warmup`` more iterations (compiles,
  allocator warm-up) and ``--steps`` timed env steps split into ``--repeats`` equal chunks.
  ``steps_per_s`` is env steps (summed over envs) / the median chunk's seconds, ``_best`` /
  ``_worst`` the fastest and slowest chunk: on a shared machine other processes come and
  go in bursts. The clock is the start of each env step, so a chunk holds whole
  iterations, logging included; the final checkpoint is outside it.
- ``--rounds R`` runs every throughput configuration R times, interleaved (all of them,
  then all again), and keeps each one's median round; ``steps_per_s_rounds`` lists all.
- Breakdown (``*_ms``, per env step, from timers around the components' calls inside the
  same loop): egac: ``env`` = ``ARAEnv.step``, ``act`` = ``learner.act``, ``buffer`` =
  ``add`` + ``sample``, ``update`` = ``learner.update``; SB3: ``env`` = its VecEnv step
  (Monitor and DummyVecEnv included), ``act`` = ``_sample_action``, ``buffer`` =
  ``replay_buffer.add``, ``update`` = ``train()`` (its replay sampling included).
  ``other`` is the rest of the loop (logging, bookkeeping). ``update_call_ms`` is the
  median time of one update call.
- FLOP floor: ``update_mflop`` counts the matrix products one update needs, worked out
  from the network sizes (forward passes, weight gradients, and input gradients only where
  autograd needs them; the target networks' forward included; biases, activations, Adam
  and the Polyak step left out). ``gemm_gflops`` is a (batch, 256) × (256, 256) product
  timed in the same process before and after the run (median of chunks), ``floor_ms`` =
  ``update_mflop`` / ``gemm_gflops`` and ``x_floor`` = ``update_call_ms`` / ``floor_ms``.
  ``gemm_ms`` times the update's own list of products (its shapes, one after the other):
  the floor that small, skinny products actually reach. Both are timed in the row's
  ``precision``: a bf16 row's floor is its products at the bf16 rate (AMX where the CPU
  has it).
- ``act1_us``: one acting step of the trained policy for one env after the run
  (``learner.act(obs, step, explore=False)`` on a (1, 9) tensor for egac — what a
  deployed controller runs, Fig. 20 —, ``model.predict`` for SB3, numpy in and out),
  median of chunks. ``act1_explore_us`` (egac): the training-time acting step with
  exploration noise (for Eg-ac before the cutoff: the ARC blend through IK and FK).
- ``compile_s``: one-off time before the steady state, summed over the components: each
  call before the timed window, less the component's median call in the window (a
  ``torch.compile``, a recompile, lazy initialisation). ``first_update_s`` and
  ``first_env_step_s`` are the raw first calls.
- ``--env-compile`` (default on, both libraries): the simulator step is ``torch.compile``d
  (``env.compile=true``; its compile is cached on disk by inductor), since the eager env
  step (several ms at one env) would otherwise hide the learners. The NaN guard of the
  env is off on both sides (the trainer turns it off; so does this script for SB3).
- Eg-ac rows run before ``algo.arc.cutoff_step`` (3000), so they time the guided phase:
  every acting step blends the actor's action with the encourager's through IK and FK, and
  the actor loss goes through the blend; after the cutoff Eg-ac runs as DDPG does.
- SB3 explores with Gaussian noise of the same std as egac's uniform ±0.002 noise
  (0.002 / √3, in SB3's normalised action units 0.023). SB3 rows run at one env, UTD 1.
- Time to threshold (``--threshold-pairs n:utd,...``): egac trains until the success rate
  of the last ``train.stats_window`` training episodes, read at each log interval, reaches
  ``--success-rate`` (with at least ``--min-episodes`` episodes), or ``--max-steps``; the
  record holds the wall time from the start of training (compiles included) and the env
  steps it took. These runs use ``--threshold-variant`` (default ``nodrop``, egac's
  defaults), egac's own warm-up (``algo.learning_starts``, or
  ``--threshold-learning-starts``) and the compiled update.
- ``--updates compiled,eager`` (default both): egac rows with the update compiled
  (``algo.compile=true``, the library default, egac/algos/functional.py) and uncompiled
  (``eager``: the same function run as is), side by side; ``update_compile_s`` is the first
  compiled update's wall time.
- ``--precision fp32,bf16`` (default fp32): egac rows with ``algo.precision`` at each value
  (bf16: the update's products in bfloat16, its state in float32), the ``prec`` column;
  SB3 rows are fp32.

Timings on a shared machine are noisy: compare records of one run, read ``loadavg`` and
``gemm_gflops`` (which falls when other processes share the core) before comparing runs,
and compare ``x_floor`` rather than milliseconds. Results are never asserted in tests.
Stable-Baselines3 is a benchmark extra (``pip install -e .[bench]``), never a dependency of
egac; without it the SB3 rows are marked absent and the egac part runs all the same.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import json
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from egac import profiling, provenance
from egac.flops import critic_layers, critic_shape, gemm_flops, shape, update_gemms
from egac.profiling import Timer, gemm_list_ms, gemm_rate, median_chunks, steady_state

LIBRARIES = ("egac", "sb3")
PRECISIONS = ("fp32", "bf16")
"""``algo.precision`` values (egac/algos/functional.py, ``PRECISIONS``)."""
ALGOS = ("ddpg", "td3", "sac", "egac")
SB3_ALGOS = ("ddpg", "td3", "sac")
VARIANTS: dict[str, tuple[str, ...]] = {
    "paper": ("algo.dropout={paper_dropout}",),
    "nodrop": ("algo.dropout=0",),
    "sb3net": ("algo.critic_state_hidden=[]", "algo.critic_action_hidden=[]",
               "algo.critic_joint_hidden={actor_hidden}", "algo.dropout=0", "algo.q_bound=null"),
}
"""egac network variants, applied after ``--set``: the paper's (egac's Fig. 5 critic with
dropout 0.5 for DDPG and Eg-ac, none for SAC), without dropout, and SB3's shapes (a flat
critic with the actor's hidden widths, as SB3's ``net_arch`` gives both, no dropout)."""
PAPER_DROPOUT = {"ddpg": 0.5, "egac": 0.5, "sac": 0.0, "td3": 0.0}
""""Ignoring half of the feature detectors" (Section 3.2); SB3's SAC, the paper's SAC
baseline, has no dropout, nor has TD3 (not in the paper)."""
SB3_MISSING = ("stable-baselines3 is not installed (pip install stable-baselines3, or "
               "pip install -e .[bench])")


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def _ints(text: str) -> list[int]:
    return [int(x) for x in _names(text)]


def _floats(text: str) -> list[float]:
    return [float(x) for x in _names(text)]


def _pairs(text: str) -> list[tuple[int, float]]:
    out = []
    for item in _names(text):
        n, sep, utd = item.partition(":")
        if not sep:
            raise argparse.ArgumentTypeError(f"{item!r}: expected num_envs:utd, e.g. 4:0.25")
        out.append((int(n), float(utd)))
    return out


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--libraries", type=_names, default=list(LIBRARIES),
                   help="comma-separated: egac, sb3 (default: both)")
    p.add_argument("--algos", type=_names, default=list(ALGOS),
                   help="comma-separated: ddpg, td3, sac, egac (SB3 has no Eg-ac)")
    p.add_argument("--variants", type=_names, default=["paper", "nodrop", "sb3net"],
                   help=f"egac network variants: {', '.join(VARIANTS)} (default: all; "
                        "nodrop is skipped for SAC and TD3, whose dropout is already 0)")
    p.add_argument("--updates", type=_names, default=["compiled", "eager"],
                   help="egac update paths: compiled (algo.compile=true, the default) and/or "
                        "eager (algo.compile=false: the same update, uncompiled)")
    p.add_argument("--precision", type=_names, default=["fp32"],
                   help="egac: algo.precision values, comma-separated: fp32 and/or bf16 "
                        "(the update's products in bfloat16; default fp32)")
    p.add_argument("--num-envs", type=_ints, default=[1], help="egac: envs per learner")
    p.add_argument("--utd", type=_floats, default=[1.0],
                   help="egac: updates per env step (train.updates_per_step)")
    p.add_argument("--steps", type=int, default=500, help="timed env steps per config")
    p.add_argument("--warmup", type=int, default=50,
                   help="untimed iterations after learning_starts")
    p.add_argument("--repeats", type=int, default=5,
                   help="chunks the timed steps are split into; the median chunk is reported")
    p.add_argument("--batch-size", type=int, default=100)
    p.add_argument("--learning-starts", type=int, default=100)
    p.add_argument("--env-compile", action=argparse.BooleanOptionalAction, default=True,
                   help="torch.compile the simulator step on both sides (default: on)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a Hydra override for every egac run; env.*, target.* and "
                        "disturbance.* ones reach SB3's env too (repeatable)")
    p.add_argument("--sb3-net-arch", type=_ints, default=None,
                   help="SB3's actor and critic hidden widths (default: egac's "
                        "algo.actor_hidden, 256,256,256 unless --set changes it)")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads per run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold-pairs", type=_pairs, default=[],
                   help="num_envs:utd pairs for the time-to-threshold runs (default: none)")
    p.add_argument("--threshold-algos", type=_names, default=["ddpg"],
                   help="algos of the time-to-threshold runs")
    p.add_argument("--threshold-learning-starts", type=int, default=None,
                   help="warm-up of the time-to-threshold runs (default: egac's "
                        "algo.learning_starts)")
    p.add_argument("--threshold-variant", default="nodrop",
                   help="network variant of the time-to-threshold runs (default nodrop: "
                        "egac's defaults)")
    p.add_argument("--success-rate", type=float, default=0.9,
                   help="time to threshold: training success rate to reach")
    p.add_argument("--min-episodes", type=int, default=20,
                   help="time to threshold: episodes the success rate needs at least")
    p.add_argument("--max-steps", type=int, default=20_000,
                   help="time to threshold: give up after this many env steps")
    p.add_argument("--rounds", type=int, default=1,
                   help="run the throughput configurations this many times, interleaved; "
                        "each record is its median round (default: 1)")
    p.add_argument("--isolate", action=argparse.BooleanOptionalAction, default=True,
                   help="run each configuration in a fresh interpreter (default: on)")
    p.add_argument("--timeout", type=float, default=3600.0,
                   help="seconds one isolated configuration may take")
    p.add_argument("--json", type=Path, default=None, help="write the records as a JSON list")
    p.add_argument("--csv", type=Path, default=None, help="write the records as CSV")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    for name, given, allowed in (("--libraries", args.libraries, LIBRARIES),
                                 ("--algos", args.algos, ALGOS),
                                 ("--threshold-algos", args.threshold_algos, ALGOS),
                                 ("--precision", args.precision, PRECISIONS),
                                 ("--variants", args.variants, tuple(VARIANTS)),
                                 ("--threshold-variant", [args.threshold_variant],
                                  tuple(VARIANTS))):
        bad = [x for x in given if x not in allowed]
        if bad:
            p.error(f"{name}: unknown {bad[0]!r}; choose from {', '.join(allowed)}")
    if min(args.steps, args.repeats, args.batch_size, args.threads, args.rounds) < 1 or (
            args.warmup < 0):
        p.error("--steps, --repeats, --rounds, --batch-size and --threads must be >= 1, "
                "--warmup >= 0")
    if args.learning_starts < args.batch_size:
        p.error("--learning-starts must be >= --batch-size")
    if any(n < 1 for n in args.num_envs) or any(u <= 0 for u in args.utd):
        p.error("--num-envs must be >= 1 and --utd > 0")
    for s in args.set:
        if "=" not in s:
            p.error(f"--set: expected KEY=VALUE, got {s!r}")
    return args


def sb3_available() -> bool:
    return importlib.util.find_spec("stable_baselines3") is not None


# ------------------------------------------------------------------------ egac side
def compose_config(spec: dict[str, Any], total_steps: int) -> Any:
    """The validated egac config of a spec, composed by Hydra as ``python -m egac.train``."""
    from egac.compose import compose
    from egac.config import validate

    overrides = [
        f"+algo={spec['algo']}", f"seed={spec['seed']}", "device=cpu",
        f"threads={spec['threads']}", f"train.total_steps={total_steps}",
        "train.progress_bar=false", "train.checkpoint_interval=0",
        f"env.num_envs={spec['num_envs']}", f"train.updates_per_step={spec['utd']}",
        f"env.compile={str(spec['env_compile']).lower()}",
        f"algo.compile={str(spec.get('update', 'compiled') == 'compiled').lower()}",
        f"algo.batch_size={spec['batch_size']}",
        f"algo.precision={spec.get('precision', 'fp32')}",
        *([f"algo.learning_starts={spec['learning_starts']}"]
          if spec.get("learning_starts") is not None else []),
        *spec.get("set", ()),
    ]
    cfg = compose(overrides)
    variant = variant_overrides(spec.get("variant", "paper"), spec["algo"],
                                list(cfg.algo.actor_hidden))
    return validate(compose([*overrides, *variant]) if variant else cfg)


def variant_overrides(variant: str, algo: str, actor_hidden: Sequence[int]) -> list[str]:
    """The Hydra overrides of an egac network variant (see :data:`VARIANTS`)."""
    widths = "[" + ",".join(str(w) for w in actor_hidden) + "]"
    return [o.format(actor_hidden=widths, paper_dropout=PAPER_DROPOUT[algo])
            for o in VARIANTS[variant]]


def _egac_shapes(cfg: Any, obs_dim: int, act_dim: int) -> tuple[dict, list[int], str, str]:
    a = cfg.algo
    critic = critic_layers(obs_dim, act_dim, a.critic_state_hidden, a.critic_action_hidden,
                           a.critic_joint_hidden)
    actor = shape([obs_dim, *a.actor_hidden, act_dim])
    twin = cfg.algo.name in ("sac", "td3")
    return critic, list(a.actor_hidden), actor, critic_shape(
        obs_dim, act_dim, a.critic_state_hidden, a.critic_action_hidden,
        a.critic_joint_hidden, twin)


def gemm_rate_in(precision: str, batch: int, width: int = 256) -> float:
    """:func:`egac.profiling.gemm_rate` with the operands in ``precision``."""
    if precision == "fp32":
        return gemm_rate(batch, width)
    import torch

    x, w = (torch.randn(*s, dtype=torch.bfloat16) for s in ((batch, width), (width, width)))
    return 2 * batch * width * width / median_chunks(lambda: torch.mm(x, w), 200, 5) / 1e9


def gemm_list_ms_in(precision: str, gemms: Sequence[Any]) -> float:
    """:func:`egac.profiling.gemm_list_ms` with the operands in ``precision``."""
    if precision == "fp32":
        return gemm_list_ms(gemms)
    import torch

    ops = [(torch.randn(m, k, dtype=torch.bfloat16), torch.randn(k, n, dtype=torch.bfloat16))
           for m, k, n in gemms]

    def run() -> None:
        for a, b in ops:
            torch.mm(a, b)

    return 1e3 * median_chunks(run, 10, 9)


def per_update(algo: str, delay: int, update_s: list[float], obs_dim: int, act_dim: int,
               actor_hidden: list[int], critic: dict, batch: int, precision: str = "fp32"
               ) -> tuple[float, float, float]:
    """``(update_call_ms, flops, gemm_ms)`` of one update, its products timed in
    ``precision``. TD3 alternates updates with and without the actor step: its figures are
    the means over a cycle of ``delay`` updates (the median call would time one kind only)."""
    full = update_gemms(algo, obs_dim, act_dim, actor_hidden, critic, batch)
    if algo != "td3":
        return (1e3 * statistics.median(update_s), gemm_flops(full),
                gemm_list_ms_in(precision, full))
    part = update_gemms(algo, obs_dim, act_dim, actor_hidden, critic, batch, actor_step=False)
    w = 1.0 / delay
    return (1e3 * statistics.fmean(update_s),
            w * gemm_flops(full) + (1 - w) * gemm_flops(part),
            w * gemm_list_ms_in(precision, full) + (1 - w) * gemm_list_ms_in(precision, part))


def measure_egac(spec: dict[str, Any]) -> dict[str, Any]:
    """Train one egac configuration with the real Trainer; its steady-state record."""
    import torch

    from egac.trainer import Trainer

    torch.set_num_threads(int(spec["threads"]))
    n, repeats = int(spec["num_envs"]), int(spec["repeats"])
    pre = math.ceil(spec["learning_starts"] / n)  # iterations before the first update
    timed = max(math.ceil(spec["steps"] / n), repeats)
    iters = pre + int(spec["warmup"]) + timed + 1
    cfg = compose_config(spec, iters * n)
    precision = cfg.algo.precision
    rate_before = gemm_rate_in(precision, cfg.algo.batch_size)
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(cfg, run_dir)
        env, learner, buffer = tr.env, tr.learner, tr.buffer
        timers = {"env": Timer(env, "step"), "act": Timer(learner, "act"),
                  "buffer_add": Timer(buffer, "add"), "buffer_sample": Timer(buffer, "sample"),
                  "update": Timer(learner, "update")}
        tr.train()
        first_timed = len(timers["env"].calls) - 1 - timed
        rec = steady_state(timers, timers["env"], n, first_timed, repeats)
        t0 = timers["env"].calls[first_timed][0]
        updates = timers["update"].within(t0, math.inf)
        obs1 = tr.obs[:1].clone()
        step = tr.global_step
        act1_s = median_chunks(lambda: learner.act(obs1, step, explore=False), 200, repeats)
        act1_explore_s = median_chunks(lambda: learner.act(obs1, step), 200, repeats)
    rate_after = gemm_rate_in(precision, cfg.algo.batch_size)
    rate = statistics.median([rate_before, rate_after])
    critic, actor_hidden, actor_s, critic_s = _egac_shapes(cfg, env.obs_dim, env.act_dim)
    update_call_ms, flops, gemm_ms = per_update(
        cfg.algo.name, getattr(cfg.algo, "policy_delay", 1), updates, env.obs_dim,
        env.act_dim, actor_hidden, critic, cfg.algo.batch_size, precision)
    rec["buffer_ms"] = rec.pop("buffer_add_ms") + rec.pop("buffer_sample_ms")
    floor_ms = flops / (rate * 1e9) * 1e3
    rec.update(
        library="egac", algo=spec["algo"], variant=spec.get("variant", "paper"),
        update=spec.get("update", "compiled"), precision=precision,
        update_compile_s=getattr(learner, "compile_seconds", None),
        num_envs=n, utd=float(spec["utd"]), batch_size=cfg.algo.batch_size,
        learning_starts=cfg.algo.learning_starts, env_compile=bool(spec["env_compile"]),
        actor=actor_s, critic=critic_s, dropout=float(cfg.algo.dropout),
        update_call_ms=update_call_ms, updates_timed=len(updates),
        update_mflop=flops / 1e6, gemm_gflops=rate, gemm_gflops_before=rate_before,
        gemm_gflops_after=rate_after, floor_ms=floor_ms, x_floor=update_call_ms / floor_ms,
        gemm_ms=gemm_ms, act1_us=1e6 * act1_s,
        act1_explore_us=1e6 * act1_explore_s,
        first_update_s=timers["update"].calls[0][1],
        first_env_step_s=timers["env"].calls[0][1],
        overrides=[*spec.get("set", ()),
                   *variant_overrides(spec.get("variant", "paper"), spec["algo"],
                                      actor_hidden)],
    )
    return rec


def measure_threshold(spec: dict[str, Any]) -> dict[str, Any]:
    """Train until the training success rate reaches the threshold; wall time and steps."""
    import torch

    from egac.trainer import Callback, Trainer

    class StopAtSuccessRate(Callback):
        """Stops the run at the first log whose success rate reaches ``target`` over at
        least ``min_eps`` episodes; ``hit`` holds when (from ``t_start``)."""

        def __init__(self) -> None:
            self.hit: dict[str, Any] = {}
            self.t_start = 0.0

        def on_log(self, trainer: Trainer, scalars: dict[str, float]) -> bool:
            rate = scalars.get("rollout/success_rate")
            if rate is not None and len(trainer.logger.window) >= min_eps and rate >= target:
                self.hit.update(steps=trainer.global_step, success=rate,
                                wall_s=time.perf_counter() - self.t_start)
                return False
            return True

    torch.set_num_threads(int(spec["threads"]))
    cfg = compose_config(spec, int(spec["max_steps"]))
    target, min_eps = float(spec["success_rate"]), int(spec["min_episodes"])
    with tempfile.TemporaryDirectory() as run_dir:
        watch = StopAtSuccessRate()
        tr = Trainer(cfg, run_dir, [watch])
        watch.t_start = time.perf_counter()  # the clock starts with training, not building
        tr.train()
        wall = time.perf_counter() - watch.t_start
        final = tr.logger.rollout_stats().get("rollout/success_rate")
        episodes = tr.logger.episodes
    hit = watch.hit
    return {
        "library": "egac", "algo": spec["algo"], "variant": spec.get("variant", "paper"),
        "num_envs": int(spec["num_envs"]), "utd": float(spec["utd"]),
        "kind": "threshold", "success_rate_target": target, "min_episodes": min_eps,
        "reached": bool(hit), "threshold_steps": hit.get("steps"),
        "threshold_wall_s": hit.get("wall_s"), "run_wall_s": wall,
        "steps_per_s": (hit.get("steps", tr.global_step)) / (hit.get("wall_s", wall)),
        "final_success_rate": hit.get("success", final), "episodes": episodes,
        "max_steps": int(spec["max_steps"]), "env_compile": bool(spec["env_compile"]),
        "batch_size": cfg.algo.batch_size, "learning_starts": cfg.algo.learning_starts,
        "precision": cfg.algo.precision, "overrides": list(spec.get("set", ())),
    }


# ------------------------------------------------------------------------ SB3 side
def measure_sb3(spec: dict[str, Any]) -> dict[str, Any]:
    """Train SB3's DDPG, TD3 or SAC on ``egac/ARA-v0`` with egac's settings; its record."""
    import dataclasses

    import gymnasium
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import DDPG, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    import egac  # noqa: F401  (registers egac/ARA-v0)

    torch.set_num_threads(int(spec["threads"]))
    repeats = int(spec["repeats"])
    timed = max(int(spec["steps"]), repeats)
    iters = int(spec["learning_starts"]) + int(spec["warmup"]) + timed + 1
    # The same env and hyper-parameters as the egac side, from the same composed config.
    cfg = compose_config({**spec, "variant": "paper", "num_envs": 1, "utd": 1.0}, iters)
    a = cfg.algo
    env = gymnasium.make("egac/ARA-v0", env_cfg=dataclasses.replace(cfg.env, num_envs=1),
                         target_cfg=cfg.target, disturbance_cfg=cfg.disturbance)
    env.unwrapped.sim.check_finite = False  # as egac's trainer does
    arch = list(spec.get("sb3_net_arch") or a.actor_hidden)
    common = dict(learning_rate=a.lr_actor, buffer_size=a.buffer_size,
                  learning_starts=a.learning_starts, batch_size=a.batch_size, tau=a.tau,
                  gamma=a.gamma, train_freq=1, gradient_steps=1,
                  policy_kwargs=dict(net_arch=arch), device="cpu", seed=cfg.seed, verbose=0)
    act_dim = env.action_space.shape[0]
    if spec["algo"] == "ddpg":
        # egac's uniform ±noise_scale noise has std noise_scale/√3; SB3 adds its noise in
        # actions normalised to [-1, 1].
        sigma = a.noise_scale / math.sqrt(3.0) / cfg.env.action_bound
        model = DDPG("MlpPolicy", env, action_noise=NormalActionNoise(
            np.zeros(act_dim), sigma * np.ones(act_dim)), **common)
    elif spec["algo"] == "td3":
        # egac's TD3 keys are SB3's (fractions of b = SB3's normalised actions); its
        # Gaussian exploration noise is in action units.
        model = TD3("MlpPolicy", env, action_noise=NormalActionNoise(
            np.zeros(act_dim), a.noise_scale / cfg.env.action_bound * np.ones(act_dim)),
            policy_delay=a.policy_delay, target_policy_noise=a.target_policy_noise,
            target_noise_clip=a.target_noise_clip, **common)
    else:
        model = SAC("MlpPolicy", env, ent_coef="auto", **common)
    rate_before = gemm_rate(a.batch_size)
    timers = {"env": Timer(model.env, "step"), "act": Timer(model, "_sample_action"),
              "buffer": Timer(model.replay_buffer, "add"), "update": Timer(model, "train")}
    model.learn(total_timesteps=iters, progress_bar=False)
    first_timed = len(timers["env"].calls) - 1 - timed
    rec = steady_state(timers, timers["env"], 1, first_timed, repeats)
    t0 = timers["env"].calls[first_timed][0]
    updates = timers["update"].within(t0, math.inf)
    obs1 = env.observation_space.sample()
    act1_s = median_chunks(lambda: model.predict(obs1, deterministic=True), 200, repeats)
    rate_after = gemm_rate(a.batch_size)
    rate = statistics.median([rate_before, rate_after])
    obs_dim = env.observation_space.shape[0]
    critic = critic_layers(obs_dim, act_dim, [], [], arch)
    update_call_ms, flops, gemm_ms = per_update(
        spec["algo"], getattr(a, "policy_delay", 1), updates, obs_dim, act_dim, arch, critic,
        a.batch_size)
    floor_ms = flops / (rate * 1e9) * 1e3
    rec.update(
        library="sb3", algo=spec["algo"], variant="sb3", num_envs=1, utd=1.0,
        batch_size=a.batch_size, learning_starts=a.learning_starts,
        env_compile=bool(spec["env_compile"]), actor=shape([obs_dim, *arch, act_dim]),
        critic=critic_shape(obs_dim, act_dim, [], [], arch, spec["algo"] in ("sac", "td3")),
        dropout=0.0, update_call_ms=update_call_ms, updates_timed=len(updates),
        update_mflop=flops / 1e6, gemm_gflops=rate, gemm_gflops_before=rate_before,
        gemm_gflops_after=rate_after, floor_ms=floor_ms, x_floor=update_call_ms / floor_ms,
        gemm_ms=gemm_ms, act1_us=1e6 * act1_s,
        first_update_s=timers["update"].calls[0][1],
        first_env_step_s=timers["env"].calls[0][1],
        sb3=stable_baselines3.__version__, overrides=[],
    )
    return rec


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    if spec.get("kind") == "threshold":
        rec = measure_threshold(spec)
    elif spec["library"] == "sb3":
        rec = measure_sb3(spec)
    else:
        rec = measure_egac(spec)
    rec.setdefault("kind", "throughput")
    return {**rec, **provenance.machine_info(), "isolated": bool(spec.get("isolated", False))}


# ------------------------------------------------------------------------ running
def _base(spec: dict[str, Any]) -> dict[str, Any]:
    """The identifying fields of a spec, for records that carry no measurement."""
    keys = ("library", "algo", "variant", "update", "precision", "num_envs", "utd", "kind")
    return {k: spec.get(k) for k in keys}


def failed(spec: dict[str, Any]) -> dict[str, Any]:
    """The record of a configuration that did not measure (an ``error`` goes with it)."""
    return {**_base(spec), "steps_per_s": None}


def make_specs(args: argparse.Namespace) -> list[dict[str, Any]]:
    common = {"steps": args.steps, "warmup": args.warmup, "repeats": args.repeats,
              "batch_size": args.batch_size, "learning_starts": args.learning_starts,
              "env_compile": args.env_compile, "set": list(args.set), "threads": args.threads,
              "seed": args.seed, "isolated": args.isolate, "kind": "throughput"}
    specs = []
    if "egac" in args.libraries:
        for algo in args.algos:
            for variant in args.variants:
                if algo in ("sac", "td3") and variant == "nodrop":
                    continue  # dropout is 0 already: the same run as "paper"
                for update, prec, n, utd in itertools.product(
                        args.updates, args.precision, args.num_envs, args.utd):
                    specs.append({**common, "library": "egac", "algo": algo,
                                  "variant": variant, "update": update, "precision": prec,
                                  "num_envs": n, "utd": utd})
    if "sb3" in args.libraries:
        for algo in (a for a in args.algos if a in SB3_ALGOS):
            specs.append({**common, "library": "sb3", "algo": algo, "variant": "sb3",
                          "update": "-", "precision": "fp32",
                          "num_envs": 1, "utd": 1.0, "sb3_net_arch": args.sb3_net_arch})
    for algo in args.threshold_algos if args.threshold_pairs else ():
        for (n, utd), prec in itertools.product(args.threshold_pairs, args.precision):
            # egac's own warm-up (algo.learning_starts, 1000), not the throughput rows'
            # --learning-starts: with the paper's 100 DDPG heads away from the target
            # (README "Learning on the ARA task") and the table would time a failure.
            specs.append({**common, "kind": "threshold", "library": "egac", "algo": algo,
                          "learning_starts": args.threshold_learning_starts,
                          "variant": args.threshold_variant, "update": "compiled",
                          "precision": prec, "num_envs": n, "utd": utd,
                          "success_rate": args.success_rate, "min_episodes": args.min_episodes,
                          "max_steps": args.max_steps})
    return specs


# ------------------------------------------------------------------------ reporting
def _fmt(x: Any, spec: str, width: int) -> str:
    return "-".rjust(width) if x is None else format(x, f">{width}{spec}")


def format_table(records: list[dict[str, Any]]) -> str:
    head = (f"{'library':<7} {'algo':<5} {'variant':<7} {'update':<8} {'prec':<4} {'n':>3} "
            f"{'utd':>5} "
            f"{'steps/s':>8} "
            f"{'(worst-best)':>13} {'env':>6} {'act':>6} {'buf':>6} {'update':>7} "
            f"{'other':>6} {'upd/call':>8} {'floor':>6} {'x_floor':>7} {'gemm':>6} "
            f"{'act1_us':>7} {'compile':>7} {'drop':>4}  actor / critic")
    lines = [head, "-" * len(head)]
    tput = [r for r in records if r.get("kind", "throughput") == "throughput"]
    for r in tput:
        ident = (f"{r['library']:<7} {r['algo']:<5} {r['variant']:<7} "
                 f"{r.get('update', '-'):<8} {r.get('precision', 'fp32'):<4} "
                 f"{r['num_envs']:>3} {r['utd']:>5.2g}")
        if r.get("absent"):
            lines.append(f"{ident}  absent: {r['absent']}")
            continue
        if "error" in r:
            lines.append(f"{ident}  error: {r['error']}")
            continue
        spread = f"({r['steps_per_s_worst']:.0f}-{r['steps_per_s_best']:.0f})"
        lines.append(
            f"{ident} {r['steps_per_s']:>8.1f} {spread:>13} {r['env_ms']:>6.2f} "
            f"{r['act_ms']:>6.2f} {r['buffer_ms']:>6.2f} {r['update_ms']:>7.2f} "
            f"{r['other_ms']:>6.2f} {r['update_call_ms']:>8.2f} {r['floor_ms']:>6.2f} "
            f"{r['x_floor']:>7.2f} {r['gemm_ms']:>6.2f} {r['act1_us']:>7.0f} "
            f"{r['compile_s']:>7.1f} {r['dropout']:>4.2g}  {r['actor']} / {r['critic']}")
    ok = [r for r in tput if "error" not in r and not r.get("absent")]
    sb3 = {r["algo"]: r for r in ok if r["library"] == "sb3"}
    ratios = [(r, r["steps_per_s"] / sb3[r["algo"]]["steps_per_s"]) for r in ok
              if r["library"] == "egac" and r["algo"] in sb3 and r["num_envs"] == 1
              and r["utd"] == 1.0]
    if ratios:
        lines += ["", "egac / SB3 steps per second (same algo, one env, UTD 1, same run):"]
        lines += [f"  {r['algo']:<5} {r['variant']:<7} {r.get('update', '-'):<8} "
                  f"{r.get('precision', 'fp32'):<4} {x:6.2f}x" for r, x in ratios]
    thr = [r for r in records if r.get("kind") == "threshold"]
    if thr:
        lines += ["", "time to a training success rate of "
                      f"{thr[0].get('success_rate_target', '?')} (egac, wall time incl. compiles):",
                  f"  {'algo':<5} {'prec':<4} {'n':>3} {'utd':>5} {'reached':>7} {'steps':>7} "
                  f"{'wall_s':>7} {'steps/s':>8} {'final_succ':>10}"]
        for r in thr:
            if "error" in r:
                lines.append(f"  {r['algo']:<5} {r.get('precision', 'fp32'):<4} "
                             f"{r['num_envs']:>3} {r['utd']:>5.2g}  error: {r['error']}")
                continue
            lines.append(
                f"  {r['algo']:<5} {r.get('precision', 'fp32'):<4} {r['num_envs']:>3} "
                f"{r['utd']:>5.2g} {r['reached']!s:>7} "
                f"{_fmt(r['threshold_steps'], 'd', 7)} {_fmt(r['threshold_wall_s'], '.1f', 7)} "
                f"{r['steps_per_s']:>8.1f} {_fmt(r['final_success_rate'], '.2f', 10)}")
    measured = [r for r in records if "cpu_model" in r]
    if measured:
        r = measured[0]
        loads = [x["loadavg"] for x in measured if x.get("loadavg") is not None]
        lines += ["", f"ms are per env step (update/call: per update); floor = update FLOPs / "
                      f"the measured (batch,256)x(256,256) GFLOP/s; gemm = the update's own "
                      f"products (both in the row's precision). torch {r['torch']}, "
                      f"{r['cpu_model']}, {r['cores']} cores, "
                      f"{r['threads']} thread(s), env compile "
                      f"{'on' if r.get('env_compile') else 'off'}, load average "
                      f"{min(loads, default=0):.1f}-{max(loads, default=0):.1f}, "
                      f"{r['date'][:10]}"]
    return "\n".join(lines)


def median_round(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """The round with the median ``steps_per_s`` (the lower middle for an even count),
    with every round's figure beside it; a configuration's first record if none ran."""
    ok = sorted((r for r in rounds if r.get("steps_per_s") is not None),
                key=lambda r: r["steps_per_s"])
    if not ok:
        return rounds[0]
    rec = dict(ok[(len(ok) - 1) // 2])
    rec.update(rounds=len(rounds), steps_per_s_rounds=[r.get("steps_per_s") for r in rounds])
    return rec


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark (CLI arguments as a list) and return its records."""
    args = parse_args(argv)
    if args.worker is not None:
        profiling.print_record(measure(json.loads(args.worker)))
        return []
    have_sb3 = sb3_available()
    specs, git = make_specs(args), provenance.code_version()
    # Throughput configurations run in interleaved rounds, so that a burst of load from
    # other processes hits every contender alike; time-to-threshold runs once.
    plan = [(r, i) for r in range(args.rounds) for i, spec in enumerate(specs)
            if r == 0 or spec["kind"] == "throughput"]
    runs: dict[int, list[dict[str, Any]]] = {i: [] for i in range(len(specs))}
    records: list[dict[str, Any]] = []
    for r, i in plan:
        spec = specs[i]
        what = (f"{spec['kind']} {spec['library']} {spec['algo']} {spec['variant']} "
                f"{spec['precision']} num_envs={spec['num_envs']} utd={spec['utd']}")
        print(f"... {what}" + (f" (round {r + 1}/{args.rounds})" if args.rounds > 1 else ""),
              file=sys.stderr, flush=True)
        if spec["library"] == "sb3" and not have_sb3:
            rec = {**_base(spec), "steps_per_s": None, "absent": SB3_MISSING}
        elif args.isolate:
            rec = profiling.run_isolated(__file__, spec, args.timeout, failed(spec),
                                         {"OMP_NUM_THREADS": str(spec["threads"])})
        else:
            rec = profiling.run_here(measure, spec, failed(spec))
        runs[i].append({**rec, "git": git})
        records = [median_round(runs[j]) for j in range(len(specs)) if runs[j]]
        if args.json:  # written as it goes, so a long run that is stopped keeps its results
            args.json.write_text(json.dumps(records, indent=2) + "\n")
    print(format_table(records))
    if args.json:
        args.json.write_text(json.dumps(records, indent=2) + "\n")
    if args.csv:
        profiling.write_csv(args.csv, records)
    return records


if __name__ == "__main__":
    main()
