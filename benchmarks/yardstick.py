"""The public yardstick: egac's DDPG, TD3 and SAC beside Stable-Baselines3's on Pendulum-v1.

Before trusting a from-scratch library, train it on a public task with published settings
and compare it with the reference implementation run the same way. Each algorithm is
trained with the RL-Baselines3-Zoo's Pendulum-v1 hyper-parameters (:data:`ZOO`) by egac
(``env=gym``, :class:`egac.trainer.Trainer`) and by SB3, over ``--seeds`` seeds each, in
this one process, one after the other, one torch thread each. Then each trained policy's
deterministic return is measured on the same ``--eval-episodes`` held-out episodes (env
``i`` seeded :data:`egac.rollout.EVAL_SEED` + i, the same starts for every policy, both
libraries through :func:`egac.rollout.rollout`)::

    python benchmarks/yardstick.py                            # 3 algos x 5 seeds x 2 libs
    python benchmarks/yardstick.py --algos ddpg --seeds 2 --json out.json
    python benchmarks/yardstick.py --seeds 1 --steps 2000 --eval-episodes 10   # smoke

What it reports, per algorithm and library: the mean deterministic return ± its standard
deviation over all evaluation episodes (the Zoo's format; the Zoo's published numbers,
:data:`ZOO_PUBLISHED`, are one run each over 750 episodes), a 95% bootstrap interval of the
mean (resampling seeds, then each drawn seed's episodes: the run-to-run spread counts),
whether egac's interval overlaps SB3's (the goal), and training steps/s (wall time of the
training loop only; egac's includes its one-off update compile, given on its own too).

Settings (the Zoo's hyperparams/{ddpg,td3,sac}.yml for Pendulum-v1, SB3's defaults for every
key they leave out; egac is given the same values key for key):

- DDPG, TD3: 20 000 steps, 10 000 of them uniform random warm-up, γ 0.98, lr 1e-3 (actor
  and critic), [400, 300] hidden layers, buffer 200 000, Gaussian exploration noise of std
  0.1 (of the [−1, 1] normalised action), one update per step, batch 256, τ 0.005; TD3's
  smoothing 0.2 clipped at 0.5 and policy delay 2 (SB3's defaults).
- SAC: the Zoo's sac.yml sets only lr 1e-3 (its −157.0 is with SB3's defaults otherwise):
  γ 0.99, [256, 256], buffer 10⁶, batch 256, τ 0.005, α tuned from 1.0 toward an entropy
  of −act_dim; 256 warm-up steps instead of SB3's 100 (:data:`ZOO`, why).
- The networks as SB3's: the critic concatenates observation and action into one MLP
  (egac: no separate branches), no dropout, unbounded Q, raw observations (egac's
  ``obs_scale`` 1). Both see actions normalised to [−1, 1].

``--steps`` below 20 000 (a smoke run) shortens the DDPG/TD3 warm-up to half the steps (at
least a batch, 256).
SB3 is a benchmark dependency only (``pip install -e .[bench]``); egac never imports it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from egac.compose import compose_config  # noqa: E402
from egac.gym_vector import GymVectorEnv  # noqa: E402
from egac.provenance import code_version, machine_summary  # noqa: E402
from egac.rollout import EVAL_SEED, deterministic_policy, rollout  # noqa: E402
from egac.trainer import Trainer  # noqa: E402

ENV_ID = "Pendulum-v1"
ALGOS = ("ddpg", "td3", "sac")
LIBS = ("egac", "sb3")


@dataclass(frozen=True)
class Zoo:
    """One algorithm's Pendulum-v1 settings (module doc)."""

    gamma: float
    learning_starts: int
    net: tuple[int, ...]
    buffer_size: int
    noise_std: float | None
    """Gaussian exploration noise (normalised actions); None for SAC."""
    lr: float = 1e-3
    batch_size: int = 256
    tau: float = 0.005


ZOO = {
    "ddpg": Zoo(gamma=0.98, learning_starts=10_000, net=(400, 300), buffer_size=200_000,
                noise_std=0.1),
    "td3": Zoo(gamma=0.98, learning_starts=10_000, net=(400, 300), buffer_size=200_000,
               noise_std=0.1),
    # SB3's default warm-up of 100 is below its batch of 256 (SB3 then samples a batch with
    # replacement from 100 transitions); egac's learners refuse a first update on less than
    # a batch, so both libraries take 256 random steps: 156 more in 20 000.
    "sac": Zoo(gamma=0.99, learning_starts=256, net=(256, 256), buffer_size=1_000_000,
               noise_std=None),
}
ZOO_PUBLISHED = {"ddpg": (-152.1, 94.3), "td3": (-151.9, 90.2), "sac": (-157.0, 88.7)}
"""The Zoo's benchmark.md, Pendulum-v1 at 20 000 steps: mean ± std of the return."""
FULL_STEPS = 20_000


@dataclass
class Run:
    """One training run and its evaluation."""

    lib: str
    algo: str
    seed: int
    steps: int
    train_s: float
    """Wall time of the training loop (egac: ``Trainer.train``; SB3: ``learn``)."""
    compile_s: float | None
    """egac's first (compiling) update, inside ``train_s``; None for SB3 or uncompiled."""
    returns: list[float]
    """Deterministic return of each evaluation episode."""

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.train_s


def warmup(zoo: Zoo, steps: int) -> int:
    """The Zoo's warm-up; a smoke run's is half its steps, but at least one batch."""
    if steps >= FULL_STEPS:
        return zoo.learning_starts
    return max(min(zoo.learning_starts, steps // 2), zoo.batch_size)


def evaluate(policy: Callable[[torch.Tensor], torch.Tensor], episodes: int) -> list[float]:
    """Deterministic returns of ``policy`` (normalised actions) on the held-out episodes."""
    env = GymVectorEnv(ENV_ID, episodes, EVAL_SEED)
    try:
        return rollout(policy, env).returns[:, 0].tolist()
    finally:
        env.close()


def egac_overrides(algo: str, zoo: Zoo, seed: int, steps: int, compile_update: bool
                   ) -> list[str]:
    net = f"[{','.join(map(str, zoo.net))}]"
    out = [f"+algo={algo}", "env=gym", f"env.id={ENV_ID}", f"seed={seed}", "device=cpu",
           "threads=1", "train.progress_bar=false", f"train.total_steps={steps}",
           "train.final_eval_episodes=0", "train.checkpoint_interval=0",
           f"train.log_interval={max(steps // 10, 1)}",
           f"algo.gamma={zoo.gamma}", f"algo.lr_actor={zoo.lr}", f"algo.lr_critic={zoo.lr}",
           f"algo.actor_hidden={net}", "algo.critic_state_hidden=[]",
           "algo.critic_action_hidden=[]", f"algo.critic_joint_hidden={net}",
           f"algo.buffer_size={zoo.buffer_size}", f"algo.learning_starts={warmup(zoo, steps)}",
           f"algo.batch_size={zoo.batch_size}", f"algo.tau={zoo.tau}", "algo.dropout=0",
           "algo.obs_scale=1", "algo.q_bound=null", f"algo.compile={compile_update}"]
    if zoo.noise_std is not None:
        out += ["algo.noise=gaussian", f"algo.noise_scale={zoo.noise_std}"]
    else:  # SB3's SAC: α tuned from 1.0 toward −act_dim
        out += ["algo.ent_coef=auto", "algo.ent_coef_init=1.0", "algo.target_entropy=auto"]
    return out


def run_egac(algo: str, seed: int, steps: int, episodes: int, out_dir: Path,
             compile_update: bool) -> Run:
    cfg = compose_config(egac_overrides(algo, ZOO[algo], seed, steps, compile_update))
    trainer = Trainer(cfg, out_dir / f"egac-{algo}-seed{seed}")
    t0 = time.perf_counter()
    trainer.train()
    train_s = time.perf_counter() - t0
    returns = evaluate(deterministic_policy(trainer.learner, trainer.global_step), episodes)
    return Run("egac", algo, seed, steps, train_s,
               getattr(trainer.learner, "compile_seconds", None), returns)


def run_sb3(algo: str, seed: int, steps: int, episodes: int) -> Run:
    import gymnasium as gym
    from stable_baselines3 import DDPG, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    zoo = ZOO[algo]
    env = gym.make(ENV_ID)
    kwargs: dict[str, Any] = dict(
        learning_rate=zoo.lr, buffer_size=zoo.buffer_size,
        learning_starts=warmup(zoo, steps), batch_size=zoo.batch_size, tau=zoo.tau,
        gamma=zoo.gamma, train_freq=1, gradient_steps=1,
        policy_kwargs=dict(net_arch=list(zoo.net)), seed=seed, device="cpu", verbose=0)
    if zoo.noise_std is not None:
        n = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), zoo.noise_std * np.ones(n))
    model = {"ddpg": DDPG, "td3": TD3, "sac": SAC}[algo]("MlpPolicy", env, **kwargs)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    train_s = time.perf_counter() - t0

    def policy(obs: torch.Tensor) -> torch.Tensor:
        action, _ = model.predict(obs.cpu().numpy(), deterministic=True)  # env units
        return torch.as_tensor(model.policy.scale_action(action), dtype=torch.float32)

    returns = evaluate(policy, episodes)
    env.close()
    return Run("sb3", algo, seed, steps, train_s, None, returns)


def bootstrap_interval(returns: np.ndarray, reps: int = 10_000, ci: float = 0.95,
                       seed: int = 0) -> tuple[float, float]:
    """95% interval of the mean return, ``returns (seeds, episodes)``: each replicate draws
    seeds with replacement, then episodes with replacement within each drawn seed."""
    rng = np.random.default_rng(seed)
    s, e = returns.shape
    seeds = rng.integers(0, s, size=(reps, s))
    eps = rng.integers(0, e, size=(reps, s, e))
    means = returns[seeds[:, :, None], eps].mean(axis=(1, 2))
    lo, hi = np.quantile(means, [(1 - ci) / 2, (1 + ci) / 2])
    return float(lo), float(hi)


def summarise(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """One row per (algo, lib): return mean, std, 95% interval, steps/s; and per algo
    whether egac's interval overlaps SB3's."""
    rows = []
    for algo in ALGOS:
        for lib in LIBS:
            mine = [r for r in runs if r.algo == algo and r.lib == lib]
            if not mine:
                continue
            x = np.array([r.returns for r in mine])
            compiles = [r.compile_s for r in mine if r.compile_s is not None]
            rows.append({
                "algo": algo, "lib": lib, "seeds": len(mine), "episodes": int(x.size),
                "steps": mine[0].steps, "mean": float(x.mean()), "std": float(x.std()),
                "seed_means": [float(m) for m in x.mean(axis=1)],
                "interval": bootstrap_interval(x),
                "steps_per_s": float(np.mean([r.steps_per_s for r in mine])),
                "compile_s": float(np.mean(compiles)) if compiles else None,
                "steps_per_s_without_compile": float(np.mean(
                    [r.steps / (r.train_s - (r.compile_s or 0.0)) for r in mine])),
            })
    for row in rows:
        other = next((o for o in rows if o["algo"] == row["algo"] and o["lib"] != row["lib"]),
                     None)
        row["overlaps_other"] = None if other is None else bool(
            row["interval"][0] <= other["interval"][1]
            and other["interval"][0] <= row["interval"][1])
    return rows


def table(rows: Sequence[dict[str, Any]]) -> str:
    head = ("| algo | library | seeds × episodes | return mean ± std | 95% interval of the "
            "mean | intervals overlap | steps/s (without compile) | Zoo published |\n"
            "|---|---|---|---:|---:|---|---:|---:|")
    lines = [head]
    for r in rows:
        zoo_mean, zoo_std = ZOO_PUBLISHED[r["algo"]]
        fps = f"{r['steps_per_s']:.0f}"
        if r["compile_s"] is not None:
            fps += f" ({r['steps_per_s_without_compile']:.0f}; compile {r['compile_s']:.0f} s)"
        overlap = {None: "–", True: "yes", False: "**no**"}[r["overlaps_other"]]
        lo, hi = r["interval"]
        lines.append(f"| {r['algo']} | {r['lib']} | {r['seeds']} × {r['episodes'] // r['seeds']}"
                     f" | {r['mean']:.1f} ± {r['std']:.1f} | [{lo:.1f}, {hi:.1f}] | {overlap} "
                     f"| {fps} | {zoo_mean} ± {zoo_std} |")
    return "\n".join(lines)


def runs_table(runs: Sequence[Run]) -> str:
    """One row per run: its mean return and steps/s (pairs run back to back share a load)."""
    lines = ["| algo | seed | library | return mean | steps/s | compile s |",
             "|---|---:|---|---:|---:|---:|"]
    for r in sorted(runs, key=lambda r: (ALGOS.index(r.algo), r.seed, LIBS.index(r.lib))):
        comp = "–" if r.compile_s is None else f"{r.compile_s:.0f}"
        lines.append(f"| {r.algo} | {r.seed} | {r.lib} | {np.mean(r.returns):.1f} "
                     f"| {r.steps_per_s:.0f} | {comp} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    p.add_argument("--libs", nargs="+", choices=LIBS, default=list(LIBS))
    p.add_argument("--seeds", type=int, default=5, help="seeds per algo and library")
    p.add_argument("--first-seed", type=int, default=0, help="seeds first..first+N-1")
    p.add_argument("--steps", type=int, default=FULL_STEPS)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--no-compile", action="store_true",
                   help="egac's update uncompiled (algo.compile=false)")
    p.add_argument("--out", type=Path, default=None,
                   help="egac's run dirs (default: a temporary directory)")
    p.add_argument("--json", type=Path, default=None, help="write every number here")
    p.add_argument("--combine", type=Path, nargs="+", default=None,
                   help="train nothing: the table of the runs in these --json files")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # both libraries, as egac's threads=1 (fair on shared cores)
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    commit = code_version()  # the code that runs, whatever is committed meanwhile
    load_before = os.getloadavg()[0]
    runs: list[Run] = []
    parts = []  # where combined runs come from: each part's own provenance
    for path in args.combine or ():
        part = json.loads(path.read_text())
        runs += [Run(**{k: v for k, v in r.items() if k != "steps_per_s"})
                 for r in part["runs"]]
        parts.append({"file": str(path), **{k: part.get(k) for k in (
            "started", "commit", "load_average_before", "load_average_after", "machine")}})
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        for algo in [] if args.combine else args.algos:
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                for lib in args.libs:
                    if lib == "egac":
                        run = run_egac(algo, seed, args.steps, args.eval_episodes, out,
                                       not args.no_compile)
                    else:
                        run = run_sb3(algo, seed, args.steps, args.eval_episodes)
                    runs.append(run)
                    print(f"{lib} {algo} seed {seed}: return {np.mean(run.returns):.1f}, "
                          f"{run.steps_per_s:.0f} steps/s", file=sys.stderr, flush=True)
    rows = summarise(runs)
    result = {
        "started": started, "commit": commit, "machine": machine_summary(),
        "load_average_before": load_before, "load_average_after": os.getloadavg()[0],
        "torch": torch.__version__, "sb3": _sb3_version(), "env": ENV_ID,
        "settings": {a: asdict(ZOO[a]) for a in sorted({r.algo for r in runs})},
        "args": vars(args),
        "combined_from": parts or None, "summary": rows,
        "runs": [asdict(r) | {"steps_per_s": r.steps_per_s} for r in runs],
    }
    print(table(rows))
    print()
    print(runs_table(runs))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=_json_default) + "\n")
    return result


def _sb3_version() -> str | None:
    try:
        import stable_baselines3
    except ImportError:
        return None
    return stable_baselines3.__version__


def _json_default(x: Any) -> Any:
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x).__name__)


if __name__ == "__main__":
    main()
