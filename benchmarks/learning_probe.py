"""Does a learner learn the ARA task in a short budget? Trained policy vs a random one.

Trains each (algo, variant, seed) with the real :class:`egac.trainer.Trainer` (configs
composed by Hydra from ``conf/``, exactly as ``python -m egac.train`` does), then rolls out
the deterministic policy (``act(..., explore=False)``: no noise, no guide) for one episode
in each of ``--eval-episodes`` envs of a fresh evaluation env, and the same for reference
policies on the same episodes (same env seed, same starts and targets):

- ``random``: uniform actions in ±b (what a learner must beat);
- ``encourager``: the paper's PD law E(s) = θᴱ·[e, ė] alone (Eq. 12), near the best
  possible here (the target is reached in about 7 steps).

Columns: ``succ`` (episodes that reach the 0.05 m threshold), ``len`` (mean episode
length; 256 = never reached), ``ret`` (mean Eq. 35 return), ``err_end`` (mean error at the
end of the episode), then training-time figures: ``tr_eps`` (episodes finished in training),
``tr_succ`` (success rate of the last 20 training episodes) and diagnostics taken on a
replay sample after training — ``q_mean`` (mean Q(s, a)), ``q_sat`` (share of |Q| above 90%
of ``algo.q_bound``), ``mu_sat`` (share of actor outputs beyond 95% of b: pinned at a
corner of the action box), ``mu_cos`` (mean cosine between μ(s) and the error e = p_t − p_a:
+1 heads for the target), ``dq_da`` (mean ‖∂Q/∂a‖ at a = μ(s), in Q per unit of normalised
action: 0 means the actor gets no gradient), ``dq_cos`` (cosine between ∂Q/∂a and e: does
the critic say "toward the target is better"?) and ``ab_on`` (share of the critic's
action-branch ReLUs that are on at a = μ(s); 0: the branch is dead, Q ignores a). For SAC
these are of the first critic and the mean action.

    python benchmarks/learning_probe.py --algos ddpg --seeds 0,1 --steps 3000
    python benchmarks/learning_probe.py --algos ddpg --variant 'paper|' \\
        --variant 'noqb|algo.q_bound=null' --variant 'nodrop|algo.q_bound=null algo.dropout=0'

``--variant 'NAME|override override ...'`` (Hydra overrides separated by spaces; repeat
the flag for more); ``--set`` adds overrides to every run. ``--json`` writes one record per
row. Nothing here is asserted; ``tests/test_learning.py`` pins the behaviour.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from egac.algos.guide import Encourager, EncouragerConfig
from egac.compose import compose_config
from egac.config import Config
from egac.rollout import (
    EVAL_SEED,
    Policy,
    deterministic_policy,
    evaluation_env,
    random_policy,
    rollout,
)
from egac.sim.obs import tracking_error
from egac.trainer import Trainer


def make_config(algo: str, seed: int, steps: int, overrides: Sequence[str]) -> Config:
    return compose_config([
        f"+algo={algo}", f"seed={seed}", f"train.total_steps={steps}", "device=cpu",
        "threads=1", "train.progress_bar=false", "train.checkpoint_interval=0", *overrides])


def evaluate(policy: Policy, cfg: Config, episodes: int, seed: int = EVAL_SEED
             ) -> dict[str, float]:
    """One episode in each of ``episodes`` envs (the training env's config): success rate,
    mean length, mean return, mean error at the episode's end."""
    s = rollout(policy, evaluation_env(cfg, episodes, seed)).summary()
    return {"succ": s["success"], "len": s["length"], "ret": s["return"],
            "err_end": s["error"]}


def encourager_policy(cfg: Config) -> Policy:
    gains = cfg.algo.encourager if hasattr(cfg.algo, "encourager") else EncouragerConfig()
    return Encourager(gains, cfg.env.action_bound)


def diagnostics(trainer: Trainer, samples: int = 1000) -> dict[str, float]:
    """Critic and actor health on a replay sample (see the module docstring)."""
    learner = trainer.learner
    inner = getattr(learner, "ddpg", learner)
    critic = getattr(inner.critic, "q1", inner.critic)
    batch = trainer.buffer.sample(min(samples, trainer.buffer.size))
    bound = inner.action_bound
    critic.eval()
    inner.actor.eval()
    with torch.no_grad():
        q = critic(batch.obs, batch.action)
        mu = inner.actor(batch.obs)
        if isinstance(mu, tuple):  # SAC's (action, log_prob): take b·tanh(mean)
            mu = inner.actor(batch.obs, deterministic=True)[0]
        branch = critic.action_branch(mu / critic.action_scale)
        ab_on = (branch > 0).float().mean().item() if len(critic.action_branch) else math.nan
    a = mu.clone().requires_grad_(True)
    grad = torch.autograd.grad(critic(batch.obs, a).sum(), a)[0] * bound
    error = tracking_error(batch.obs)
    qb = critic.q_bound
    return {
        "q_mean": q.mean().item(),
        "q_sat": (q.abs() > 0.9 * qb).float().mean().item() if qb else 0.0,
        "mu_sat": (mu.abs() > 0.95 * bound).float().mean().item(),
        "mu_cos": F.cosine_similarity(mu, error, dim=-1).mean().item(),
        "dq_da": grad.norm(dim=-1).mean().item(),
        "dq_cos": F.cosine_similarity(grad, error, dim=-1).mean().item(),
        "ab_on": ab_on,
    }


def run_one(algo: str, variant: str, overrides: Sequence[str], seed: int, steps: int,
            eval_episodes: int) -> dict[str, Any]:
    cfg = make_config(algo, seed, steps, overrides)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = Trainer(cfg, Path(run_dir))
        result = trainer.train()
        wall = time.perf_counter() - t0
        import pandas as pd

        eps = pd.read_csv(Path(run_dir) / "episodes.csv")
    row: dict[str, Any] = {"algo": algo, "variant": variant, "seed": seed}
    row.update(evaluate(deterministic_policy(trainer.learner, trainer.global_step), cfg,
                        eval_episodes))
    row.update(tr_eps=result.episodes,
               tr_succ=float(eps["success"].tail(20).mean()) if len(eps) else 0.0)
    row.update(diagnostics(trainer))
    row.update(wall_s=wall, overrides=" ".join(overrides))
    return row


COLUMNS = ("algo", "variant", "seed", "succ", "len", "ret", "err_end", "tr_eps", "tr_succ",
           "q_mean", "q_sat", "mu_sat", "mu_cos", "dq_da", "dq_cos", "ab_on", "wall_s")


def fmt(v: Any) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else (f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}")
    return str(v)


def print_table(rows: Sequence[dict[str, Any]], file=sys.stdout) -> None:
    table = [[fmt(r.get(c, "")) for c in COLUMNS] for r in rows]
    widths = [max(len(c), *(len(t[i]) for t in table)) for i, c in enumerate(COLUMNS)]
    print("  ".join(c.rjust(w) for c, w in zip(COLUMNS, widths, strict=True)), file=file)
    for t in table:
        print("  ".join(x.rjust(w) for x, w in zip(t, widths, strict=True)), file=file)


def mean_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (algo, variant): the mean over seeds (``seed`` column: ``mean``)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["algo"], r["variant"]), []).append(r)
    out = []
    for (algo, variant), rs in groups.items():
        m: dict[str, Any] = {"algo": algo, "variant": variant, "seed": f"mean/{len(rs)}"}
        for c in COLUMNS[3:]:
            vals = [r[c] for r in rs if isinstance(r.get(c), int | float)]
            m[c] = statistics.fmean(vals) if vals else float("nan")
        out.append(m)
    return out


def parse_variant(spec: str) -> tuple[str, list[str]]:
    name, _, ovs = spec.partition("|")
    return name.strip() or "default", ovs.split()


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default="ddpg,sac,egac")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--variant", action="append", default=[],
                   help="'NAME|override override ...' (repeatable); default: the defaults")
    p.add_argument("--set", action="append", default=[], help="override for every run")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    variants = [parse_variant(v) for v in args.variant] or [("default", [])]
    seeds = [int(s) for s in args.seeds.split(",")]

    ref_cfg = make_config("egac", 0, args.steps, args.set)
    rows: list[dict[str, Any]] = []
    for name, policy in (("random", random_policy(ref_cfg.env.action_bound)),
                         ("encourager", encourager_policy(ref_cfg))):
        rows.append({"algo": name, "variant": "-", "seed": "-",
                     **evaluate(policy, ref_cfg, args.eval_episodes)})
    print_table(rows)
    for algo in args.algos.split(","):
        for name, ovs in variants:
            for seed in seeds:
                row = run_one(algo, name, [*args.set, *ovs], seed, args.steps,
                              args.eval_episodes)
                rows.append(row)
                print_table([row])
                sys.stdout.flush()
    print("\nall runs (eval: deterministic policy, "
          f"{args.eval_episodes} episodes, env seed {EVAL_SEED}; steps={args.steps}):")
    print_table([*rows, *mean_rows([r for r in rows if "wall_s" in r])])
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
