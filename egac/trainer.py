"""The training loop every learner shares: collect, store, update, log, checkpoint.

One iteration steps all ``env.num_envs`` environments once::

    action = learner.act(obs, global_step)          # random before algo.learning_starts
    out = env.step(action)                          # auto-resets done envs in the same step
    reward = learner.transform_reward(obs, out.final_obs, out.reward, out.terminated)  # if any
    stored = learner.stored_action(action)          # if any (a residual guide's r)
    buffer.add(obs, stored, reward, out.final_obs, out.terminated)
    learner.on_episode_end(out.terminated | out.truncated)
    global_step += num_envs
    if buffer.size >= learning_starts:   # the learner's (a guide's), else algo.learning_starts
        updates_per_step · num_envs × learner.update(buffer.sample(batch), global_step)

``env`` is the batched ARA simulator or, with ``env.kind=gym``, a gymnasium env behind
the same interface (:class:`egac.gym_vector.GymVectorEnv`).

``final_obs`` (the true last observation, not the reset one) goes into the buffer and only
``terminated`` stops the bootstrap: a time-limit truncation is not the end of the task
(DESIGN.md §3). ``global_step`` counts transitions, summed over envs; ``act`` sees the count
before the step, ``update`` the count after it.

Nothing in the loop reads a tensor back to the host (but a gymnasium env, which takes its
actions as numpy arrays): update metrics are summed on the device, episode ends are staged
on the device (:class:`egac.logger.Logger`), and both are fetched once per
``train.log_interval``. That is also when the losses and the learner's
parameters are checked for NaN/inf (and again before every checkpoint), so a diverged run
stops with a message and its last checkpoint is a good one.

Callbacks (:class:`Callback`, in the Stable-Baselines3 manner) watch a run from outside:
``on_step`` after each iteration (env step and its updates), ``on_log`` after each log
write with the scalars written, ``on_checkpoint`` after each checkpoint with its path. One
that returns ``False`` stops the run cleanly: the trainer writes a checkpoint at that step
(which ``resume=`` continues like any other) and the :class:`TrainResult` says
``stopped_early``. Without callbacks the loop does no more than before; with them, what a
callback reads (a tensor's value, say) is its own cost.

Seeding: ``seed`` seeds python, numpy and torch's global RNG (which dropout draws from),
the env, the learner's generator and (with a derived seed) the buffer's. All of them go
into checkpoints, so on CPU a run resumed at step k continues exactly like the run that was
never stopped. That includes the replay buffer: each checkpoint holds its filled rows
(``train.save_buffer``, on by default; with it off, checkpoints are smaller and a resumed
run refills the buffer first, so it no longer matches). A gymnasium env's state cannot be
saved: a resumed gym run starts new episodes there and warns that it no longer matches.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import random
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import Tensor
from tqdm import tqdm

from egac.algos.base import Learner
from egac.algos.functional import precision_warning
from egac.buffer import ReplayBuffer
from egac.checkpoint import (
    CHECKPOINT_DIR,
    CheckpointError,
    check_compatible,
    checkpoint_path,
    config_differences,
    load_checkpoint,
    save_checkpoint,
)
from egac.config import Config, resolve_device, to_primitive
from egac.config import make_learner as build_learner
from egac.gym_vector import GymVectorEnv
from egac.heap import check_retain_heap, retain_heap_scope
from egac.logger import Logger, flatten_hparams
from egac.numerics import check_flush_denormal, flush_denormal_scope
from egac.rollout import EVAL_SEED, compare_with_baselines
from egac.sim.env import ARAEnv
from egac.sim.scalar import SingleARAEnv, unsupported

Env = ARAEnv | SingleARAEnv | GymVectorEnv
"""What the loop steps: the ARA simulator (one env on scalars where it can:
:class:`~egac.sim.scalar.SingleARAEnv`), or a gymnasium env (``env.kind``)."""

log = logging.getLogger(__name__)

RESUMABLE_CHANGES = ("resume", "threads", "flush_denormal", "retain_heap", "device",
                     "train.total_steps", "train.progress_bar", "train.log_interval",
                     "train.checkpoint_interval", "train.save_buffer")
"""Config keys a resumed run may change without changing what it computes."""
HPARAM_SKIP = ("resume", "threads", "retain_heap", "train.progress_bar")
"""Config keys left out of the TensorBoard hyper-parameters: they do not change results."""


class NonFiniteError(RuntimeError):
    """A loss or parameter became NaN/inf; the run stops before writing a checkpoint."""


class RunDirError(RuntimeError):
    """A place the run must write to is not writable; the message names the path."""


def check_writable(run_dir: str | Path, files: Sequence[str] = ("episodes.csv",)) -> None:
    """Raise :class:`RunDirError` unless the run can write all it will write: files in
    ``run_dir`` (events, the episode table's rewrite) and in its ``checkpoints/``, and the
    existing ``files`` it appends to.

    Each directory is made if missing and a probe file is created in it and removed, so the
    check is what the kernel allows — root ignores permission bits, not an immutable
    directory (``chattr +i``), a read-only mount or a file where a directory must be — and
    leaves no file behind: a ``checkpoints/`` made for the probe is removed again, so a run
    refused later (a bad config value) leaves nothing in a fresh run dir.
    """
    run_dir = Path(run_dir)
    where = run_dir
    try:
        for where in (run_dir, run_dir / CHECKPOINT_DIR):
            made = not where.exists()
            where.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=where)
            os.close(fd)
            os.unlink(probe)
            if made and where != run_dir:
                where.rmdir()
        for name in files:
            where = run_dir / name
            if where.exists():
                where.open("a").close()  # appending without writing changes nothing
    except OSError as e:
        why = ("a file is where this directory must be"
               if where.exists() and not where.is_dir() and where.suffix == ""
               else e.strerror or type(e).__name__)
        raise RunDirError(f"{where}: not writable ({why}); the run "
                          f"writes its events, episodes.csv and {CHECKPOINT_DIR}/ under "
                          f"{run_dir}: choose a writable hydra.run.dir") from None


@dataclass
class TrainResult:
    """What a finished run leaves behind."""

    run_dir: Path
    global_step: int
    episodes: int
    updates: int
    last_checkpoint: Path | None
    stats: dict[str, float]
    """The final ``rollout/*`` means."""
    stopped_early: bool = False
    """A callback stopped the run before ``train.total_steps``."""
    final_eval: dict[str, dict[str, float]] | None = None
    """``train.final_eval_episodes`` held-out episodes of the trained policy, random and
    the encourager (:func:`egac.rollout.compare_with_baselines`); None when off."""


class Callback:
    """Hooks into :meth:`Trainer.train` (the names and meaning of Stable-Baselines3's).

    Each hook may return ``False`` to stop the run (a final checkpoint is written at that
    step); ``None`` or ``True`` lets it go on. The trainer is passed in, so a hook reads
    ``trainer.global_step``, ``trainer.learner``, ``trainer.logger`` as it needs.
    """

    def on_step(self, trainer: Trainer) -> bool | None:
        """After every iteration: ``num_envs`` env steps and their updates."""
        return None

    def on_log(self, trainer: Trainer, scalars: dict[str, float]) -> bool | None:
        """After every log write (each ``train.log_interval`` and at the end), with the
        scalars just written (``rollout/*``, ``train/*``, ``time/*``)."""
        return None

    def on_checkpoint(self, trainer: Trainer, path: Path) -> bool | None:
        """After every checkpoint written (the final one too), with its path."""
        return None


def _stops(answers: Sequence[bool | None]) -> bool:
    return any(a is False for a in answers)


def derive_seed(seed: int, stream: int) -> int:
    """An independent 32-bit seed for the ``stream``-th generator of a run."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # all devices


def rng_state(device: torch.device) -> dict[str, Any]:
    """Global RNG states as tensors and plain containers (weights_only-loadable)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": pos,
                  "has_gauss": has_gauss, "cached_gaussian": cached},
        "torch": torch.get_rng_state(),
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    npst = state["numpy"]
    np.random.set_state((npst["kind"], npst["keys"].numpy().astype(np.uint32), npst["pos"],
                         npst["has_gauss"], npst["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


ARA_SCALED_KEYS = ("obs_scale", "noise_scale", "q_bound")
"""Learner keys whose defaults are the ARA's scales (metres, ±0.05 actions, returns of a
few units): on another env they must be set for it."""


def ara_scaled_defaults(algo: Any) -> list[str]:
    """``algo.<key>=<value>`` of each :data:`ARA_SCALED_KEYS` key still at its default."""
    fields = {f.name: f for f in dataclasses.fields(algo)}
    out = []
    for key in ARA_SCALED_KEYS:
        f = fields.get(key)
        if f is not None and getattr(algo, key) is not None and getattr(algo, key) == f.default:
            out.append(f"algo.{key}={getattr(algo, key):g}")
    return out


def make_env(cfg: Config, device: torch.device) -> Env:
    """The env of ``env.kind``, seeded with the run's seed."""
    if cfg.env.kind == "gym":
        ara = ara_scaled_defaults(cfg.algo)
        if ara:
            log.warning("env.kind=gym (%s): %s are defaults scaled for the ARA; set them "
                        "for this env (README \"Other gymnasium envs\"; "
                        "benchmarks/yardstick.py for Pendulum-v1)", cfg.env.id, ", ".join(ara))
        return GymVectorEnv(cfg.env.id, cfg.env.num_envs, cfg.seed, device)
    env: ARAEnv | SingleARAEnv
    if cfg.env.num_envs == 1 and unsupported(cfg.env, device) is None:
        # One env on the CPU, eager: the same step on float32 scalars, bit for bit ARAEnv's
        # (tests/test_gym_adapter.py, tests/test_single_env.py) at a fifth of its time.
        env = SingleARAEnv(cfg.env, cfg.target, cfg.disturbance, seed=cfg.seed)
    else:
        env = ARAEnv(cfg.env, cfg.target, cfg.disturbance, device=device, seed=cfg.seed)
    # The env's own NaN guard reads a flag back every step; the trainer checks the learner
    # (where a NaN action would come from) at log intervals instead.
    env.check_finite = False
    return env


def make_learner(cfg: Config, env: Env, device: torch.device) -> Learner:
    """The run's learner, with its guide (``algo.guide``) where it has one."""
    return build_learner(cfg.algo, env.obs_dim, env.act_dim, env.action_bound, device,
                         cfg.seed)


def make_buffer(cfg: Config, env: Env, device: torch.device) -> ReplayBuffer:
    return ReplayBuffer(cfg.algo.buffer_size, env.obs_dim, env.act_dim, device,
                        derive_seed(cfg.seed, 1))


def add_metrics(sums: dict[str, Tensor], metrics: dict[str, Tensor]) -> None:
    """Add one update's detached metrics to the running ``sums``, on the device (no sync)."""
    for name, value in metrics.items():
        acc = sums.get(name)
        sums[name] = value if acc is None else acc + value


def float_tensors(tree: Any, prefix: str = "") -> list[tuple[str, Tensor]]:
    """``(dotted name, tensor)`` of every floating tensor in a nested state dict."""
    if isinstance(tree, Tensor):
        return [(prefix, tree)] if tree.is_floating_point() else []
    if isinstance(tree, dict):
        return [x for k, v in tree.items() for x in float_tensors(v, f"{prefix}.{k}")]
    if isinstance(tree, list | tuple):
        return [x for i, v in enumerate(tree) for x in float_tensors(v, f"{prefix}.{i}")]
    return []


def diverged_sim_message(cfg: Config) -> str:
    """What to say when the simulation's joint state went non-finite: the settings that
    make the integration unstable, and how to fix them (the defaults are stable: 10⁸
    random env-steps without a non-finite value, benchmarks/RESULTS.md)."""
    e = cfg.env
    h = e.control_dt / e.substeps
    return (f"the simulation diverged (non-finite joint state): env.servo.omega={e.servo.omega:g}, "
            f"env.servo.zeta={e.servo.zeta:g}, env.control_dt={e.control_dt:g}, "
            f"env.substeps={e.substeps} (h = {h:.4g} s), env.integrator={e.integrator} "
            "are unstable together; use more env.substeps, env.integrator=rk4, or a damping "
            "ratio near 1 (defaults: omega=30, zeta=1, substeps=10)")


EVAL_COLUMNS = (("success", "success_rate", "success"),
                ("error", "final_error", "final error [m]"),
                ("length", "ep_len", "episode length"),
                ("return", "ep_rew_mean", "return"))
"""(summary key, TensorBoard / CSV name, table heading) of each final-eval measure."""


def final_evaluation(cfg: Config, learner: Learner, global_step: int, run_dir: Path,
                     logger: Logger, device: torch.device) -> dict[str, dict[str, float]]:
    """The trained policy alone (no exploration, no guide) beside random actions and the
    encourager on ``train.final_eval_episodes`` held-out episodes: a table in the log,
    ``final_eval.csv`` in ``run_dir`` and ``eval/*`` scalars (``eval/success_rate`` ...
    for the policy, ``eval/random/*`` and ``eval/encourager/*`` for the baselines).

    The training curve alone misleads: early on Eg-ac's guide does most of the work, so
    its training success falls when the actor takes over, whatever the actor learned.
    The solo trainer and the population trainer (each member) both end with it.

    On a gymnasium env (``env.kind=gym``) the baselines are random actions only (the
    encourager is the ARA's) and there is no tracking error: the policy and random, with
    success (where the env reports ``is_success``), length and return.
    """
    n = cfg.train.final_eval_episodes
    t0 = time.perf_counter()
    results = compare_with_baselines(cfg, learner, global_step, n, device)
    columns = EVAL_COLUMNS if cfg.env.kind == "ara" else tuple(
        c for c in EVAL_COLUMNS if c[0] != "error")
    rows = [{"policy": name, "step": global_step, "episodes": n,
             **{col: summary[key] for key, col, _ in columns}}
            for name, summary in results.items()]
    pd.DataFrame(rows).to_csv(Path(run_dir) / "final_eval.csv", index=False)
    scalars = {}
    for name, summary in results.items():
        prefix = "eval/" if name == "policy" else f"eval/{name}/"
        scalars.update({prefix + col: summary[key] for key, col, _ in columns})
    logger.log_scalars(global_step, scalars)
    heads = [head for _, _, head in columns]
    lines = [f"{'':<12}" + "".join(f"{h:>17}" for h in heads)]
    lines += [f"{name:<12}" + "".join(f"{summary[key]:>17.3f}"
                                      for key, _, _ in columns)
              for name, summary in results.items()]
    log.info("final evaluation at step %d: %d held-out episodes (env seed %d) each, "
             "the policy without exploration or guide (%.1f s)\n%s", global_step,
             n, EVAL_SEED, time.perf_counter() - t0, "\n".join(lines))
    return results


def stop_message(what: str, global_step: int, last_checkpoint: Path | None) -> str:
    """What a run that went non-finite says: ``what`` at which step, and which of its
    checkpoints is the last good one (the check runs before every checkpoint)."""
    where = (f"the last good checkpoint is {last_checkpoint}" if last_checkpoint
             else "no checkpoint was written before it")
    return f"{what} at step {global_step}: stopping the run; {where}"


def refuse_used_run_dir(run_dir: Path) -> None:
    """Raise ``FileExistsError`` if ``run_dir`` holds another run's results."""
    ckpts = run_dir / CHECKPOINT_DIR
    if any(ckpts.glob("step_*.pt")) or (run_dir / "episodes.csv").exists():
        raise FileExistsError(
            f"{run_dir} already holds another run's results (episodes.csv or "
            f"{CHECKPOINT_DIR}/); choose a new hydra.run.dir, or continue that run with "
            f"resume={run_dir}"
        )


class Trainer:
    """Builds env, buffer, learner and logger for a validated config and runs the loop.

    Args:
        cfg: the validated config (:func:`egac.config.validate`).
        run_dir: where events, ``episodes.csv`` and ``checkpoints/`` go (Hydra's run dir).
        callbacks: :class:`Callback` s called in this order at each hook.
    """

    def __init__(self, cfg: Config, run_dir: str | Path,
                 callbacks: Sequence[Callback] = ()) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.callbacks = list(callbacks)
        # A checkpoint is read and checked in full before anything is written, so a failed
        # start leaves no trace in the run directory.
        ckpt = load_checkpoint(cfg.resume) if cfg.resume else None
        in_place = (ckpt is not None
                    and Path(ckpt["path"]).resolve().parent.parent == self.run_dir.resolve())
        if not in_place:
            refuse_used_run_dir(self.run_dir)
        self.device = resolve_device(cfg.device)
        check_flush_denormal(cfg.flush_denormal)  # before any work; set by train()
        check_retain_heap(cfg.retain_heap)
        slow = precision_warning(cfg.algo.precision, self.device)
        if slow:
            log.warning(slow)
        # Before any work: a run that cannot save must not train first and fail at step one
        # checkpoint_interval with an episodes.csv already written.
        check_writable(self.run_dir)
        self.config_tree = to_primitive(cfg)
        seed_everything(cfg.seed)
        self.env = make_env(cfg, self.device)
        self.learner = make_learner(cfg, self.env, self.device)
        self.buffer = make_buffer(cfg, self.env, self.device)

        self.global_step = 0
        self.updates = 0
        self.pending_updates = 0.0
        self._acc: dict[str, Tensor] = {}
        self._acc_count = 0
        self.last_checkpoint: Path | None = None
        self._nonfinite_action = torch.zeros((), dtype=torch.bool, device=self.device)
        self.obs = self.env.reset()

        if ckpt is not None:
            self._resume(ckpt)
        hparams = {k: v for k, v in flatten_hparams(self.config_tree).items()
                   if k not in HPARAM_SKIP}
        self.logger = Logger(self.run_dir, self.env.num_envs, hparams,
                             cfg.train.stats_window,
                             resume_step=self.global_step if in_place else None)
        if ckpt is not None:
            self.logger.load_state_dict(ckpt["state"]["logger"])

    # ------------------------------------------------------------------ checkpoints
    def meta(self) -> dict[str, Any]:
        return {
            "algo": self.cfg.algo.name,
            "obs_dim": self.env.obs_dim,
            "act_dim": self.env.act_dim,
            "num_envs": self.env.num_envs,
            "global_step": self.global_step,
            "updates": self.updates,
            "torch": str(torch.__version__),
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything a checkpoint holds, declared in this one place."""
        return {
            "trainer": {
                "global_step": self.global_step,
                "updates": self.updates,
                "pending_updates": self.pending_updates,
                "obs": self.obs,
                "metric_sums": dict(self._acc),
                "metric_count": self._acc_count,
            },
            "learner": self.learner.state_dict(),
            "env": self.env.state_dict(),
            "buffer": self.buffer.state_dict() if self.cfg.train.save_buffer else None,
            "logger": self.logger.state_dict(),
            "rng": rng_state(self.device),
        }

    def _resume(self, ckpt: dict[str, Any]) -> None:
        path = ckpt["path"]
        check_compatible(ckpt, {k: v for k, v in self.meta().items()
                                if k in ("algo", "obs_dim", "act_dim", "num_envs")})
        changed = [k for k in config_differences(ckpt["config"], self.config_tree)
                   if k not in RESUMABLE_CHANGES]
        if changed:
            log.warning("resuming %s with a changed config: %s", path, ", ".join(changed))
        state = ckpt["state"]
        parts = [("learner", self.learner), ("env", self.env)]
        if state.get("buffer") is not None:
            parts.append(("buffer", self.buffer))
        else:
            log.warning("checkpoint %s holds no replay buffer (it was written with "
                        "train.save_buffer=false): the buffer refills to "
                        "algo.learning_starts before updates resume, so the run will not "
                        "match an uninterrupted one", path)
        for name, part in parts:
            try:
                part.load_state_dict(state[name])
            except (KeyError, ValueError, RuntimeError, TypeError) as e:
                hint = f" (changed config keys: {', '.join(changed)})" if changed else ""
                raise CheckpointError(f"checkpoint {path}: its {name} state does not fit this "
                                      f"run{hint}: {type(e).__name__}: {e}") from None
        try:
            tr = state["trainer"]
            self.global_step = int(tr["global_step"])
            self.updates = int(tr["updates"])
            self.pending_updates = float(tr["pending_updates"])
            self.obs = tr["obs"].to(self.device)
            self._acc = {k: v.to(self.device) for k, v in tr["metric_sums"].items()}
            self._acc_count = int(tr["metric_count"])
            set_rng_state(state["rng"])
        except (KeyError, ValueError, RuntimeError, TypeError, AttributeError) as e:
            raise CheckpointError(f"checkpoint {path}: incomplete trainer or RNG state "
                                  f"({type(e).__name__}: {e})") from None
        if isinstance(self.env, GymVectorEnv):
            # The gymnasium envs restarted in load_state_dict; the episodes in progress at
            # the checkpoint are gone, so the loop goes on from the new first observations.
            self.obs = self.env.observe()
            log.warning("resuming %s on gymnasium env %s: its state cannot be checkpointed, "
                        "so new episodes start here (seeded from the run's seed and step); "
                        "learner, buffer and RNGs continue, but the run no longer matches "
                        "an uninterrupted one", path, self.env.id)
        self.last_checkpoint = Path(path)
        if self.global_step >= self.cfg.train.total_steps:
            raise CheckpointError(f"checkpoint {path} is at step {self.global_step}, "
                                  f"train.total_steps={self.cfg.train.total_steps}: nothing "
                                  "left to train; raise train.total_steps to continue")
        log.info("resumed from %s at step %d", path, self.global_step)

    def save(self) -> Path:
        """Check for NaN/inf, then write ``checkpoints/step_<global_step>.pt`` atomically."""
        self._check_finite()
        self.logger.flush()
        path = save_checkpoint(checkpoint_path(self.run_dir, self.global_step), self.meta(),
                               self.config_tree, self.state_dict())
        self.last_checkpoint = path
        log.info("checkpoint %s", path)
        return path

    # ------------------------------------------------------------------ health and logs
    def _stop(self, what: str) -> None:
        raise NonFiniteError(stop_message(what, self.global_step, self.last_checkpoint))

    def _check_finite(self) -> dict[str, float]:
        """Mean update metrics since the last log (one sync); stop on NaN/inf anywhere.

        The simulation is checked first: a diverging integration (an unstable servo or
        time step) makes the observations, then the losses, non-finite, and the message
        must blame the env settings, not the critic — unless a non-finite action was fed
        to it (a diverged policy), which the learner checks below then name."""
        env = self.env
        if isinstance(env, ARAEnv | SingleARAEnv):
            sim_ok = torch.isfinite(env.q).all() & torch.isfinite(env.qd).all()
            if not bool(sim_ok | self._nonfinite_action):
                self._stop(diverged_sim_message(self.cfg))
        means: dict[str, float] = {}
        if self._acc:
            values = (torch.stack(list(self._acc.values())) / self._acc_count).tolist()
            means = dict(zip(self._acc, values, strict=True))
            for k, v in means.items():
                if not np.isfinite(v):
                    self._stop(f"non-finite train/{k} ({v})")
        tensors = float_tensors(self.learner.state_dict(), "learner")
        if tensors and not bool(torch.stack([t.isfinite().all() for _, t in tensors]).all()):
            bad = next(name for name, t in tensors if not bool(t.isfinite().all()))
            self._stop(f"non-finite values in {bad}")
        return means

    def _log(self, bar: tqdm, t_start: float, step_start: int) -> dict[str, float]:
        means = self._check_finite()
        self._acc, self._acc_count = {}, 0
        self.logger.flush_episodes()
        scalars: dict[str, float] = dict(self.logger.rollout_stats())
        scalars.update({f"train/{k}": v for k, v in means.items()})
        if self.updates:
            scalars["train/n_updates"] = float(self.updates)
        act = self.learner.act_metrics()
        if act:
            values = torch.stack([v.float() for v in act.values()]).tolist()
            scalars.update(zip(act, values, strict=True))
        compile_s = getattr(self.learner, "compile_seconds", None)
        if compile_s is not None:  # the first compiled update; fps below includes it
            scalars["time/compile_s"] = compile_s
        elapsed = time.perf_counter() - t_start
        scalars["time/fps"] = (self.global_step - step_start) / max(elapsed, 1e-9)
        scalars["time/episodes"] = float(self.logger.episodes)
        scalars["time/time_elapsed"] = self.logger.wall_time
        self.logger.log_scalars(self.global_step, scalars)
        if "rollout/ep_rew_mean" in scalars:
            bar.set_postfix(ret=f"{scalars['rollout/ep_rew_mean']:.2f}",
                            success=f"{scalars['rollout/success_rate']:.2f}", refresh=False)
        return scalars

    def _checkpoint(self) -> bool:
        """:meth:`save`, then the callbacks' ``on_checkpoint``; True if one says stop."""
        path = self.save()
        return _stops([c.on_checkpoint(self, path) for c in self.callbacks])

    def _first_compiled_update(self, bar: tqdm, batch_size: int, step: int
                               ) -> dict[str, Tensor]:
        """The first update, which compiles it: said in the log and the bar, and timed."""
        log.info("compiling the update (one-off, ~30 s; algo.compile=false skips it)")
        bar.set_description(f"{self.cfg.algo.name} (compiling the update…)")
        t0 = time.perf_counter()
        metrics = self.learner.update(self.buffer.sample(batch_size), step)
        if getattr(self.learner, "compile_seconds", None) is not None:
            log.info("compiled the update in %.1f s", time.perf_counter() - t0)
        else:  # the step has warned why; the run goes on uncompiled
            log.info("the update runs uncompiled (%.1f s)", time.perf_counter() - t0)
        bar.set_description(self.cfg.algo.name)
        return metrics

    # ------------------------------------------------------------------ final evaluation
    def final_evaluation(self) -> dict[str, dict[str, float]]:
        """:func:`final_evaluation` of this run's trained learner."""
        return final_evaluation(self.cfg, self.learner, self.global_step, self.run_dir,
                                self.logger, self.device)

    # ------------------------------------------------------------------ the loop
    def train(self) -> TrainResult:
        """Run until ``train.total_steps`` or a callback stops it; checkpoints at intervals
        and at the end. Computes under the config's ``flush_denormal`` and leaves the
        process's float mode as it found it (egac/numerics.py); allocates under its
        ``retain_heap`` (egac/heap.py)."""
        with (flush_denormal_scope(self.cfg.flush_denormal),
              retain_heap_scope(self.cfg.retain_heap)):
            return self._train()

    def _train(self) -> TrainResult:
        tc, env, buffer, learner = self.cfg.train, self.env, self.buffer, self.learner
        total, n = tc.total_steps, env.num_envs
        log_every, ckpt_every = tc.log_interval, tc.checkpoint_interval
        # A guide may hold updates back further (the demos guide, egac/algos/guided.py).
        learning_starts = getattr(learner, "learning_starts", self.cfg.algo.learning_starts)
        batch_size = self.cfg.algo.batch_size
        updates_per_iter = tc.updates_per_step * n
        # Optional learner hook: reward shaping before storage (Eg-ac's HRLP). Episode
        # returns in the logs stay the env's own Eq. 35 returns, comparable across learners.
        transform_reward = getattr(learner, "transform_reward", None)
        # Optional learner hook: what the buffer stores for the executed action (a residual
        # guide stores the residual it chose, egac/algos/guided.py).
        stored_action = getattr(learner, "stored_action", None)
        callbacks = self.callbacks
        # The first update of a process compiles (algo.compile): tens of seconds in which
        # the bar would otherwise look frozen.
        announce_compile = bool(getattr(self.cfg.algo, "compile", False))
        stop = False
        step_start, t_start = self.global_step, time.perf_counter()
        obs = self.obs
        bar = tqdm(total=total, initial=self.global_step, unit="step", dynamic_ncols=True,
                   disable=not tc.progress_bar, desc=self.cfg.algo.name)
        try:
            while self.global_step < total:
                action = learner.act(obs, self.global_step)
                # Kept on the device (no sync): whether the policy ever answered a finite
                # observation with a non-finite action (then the learner diverged first).
                self._nonfinite_action |= (~torch.isfinite(action).all()
                                           & torch.isfinite(obs).all())
                out = env.step(action)
                reward = out.reward
                if transform_reward is not None:
                    reward = transform_reward(obs, out.final_obs, reward, out.terminated)
                if stored_action is not None:
                    action = stored_action(action)
                # The true next state, not the auto-reset one; truncation still bootstraps.
                buffer.add(obs, action, reward, out.final_obs, out.terminated)
                done = out.terminated | out.truncated
                learner.on_episode_end(done)
                prev = self.global_step
                self.global_step = step = prev + n
                self.logger.stage_episodes(step, done, out.episode_return, out.episode_length,
                                           out.success)
                self.obs = obs = out.obs

                if buffer.size >= learning_starts:
                    self.pending_updates += updates_per_iter
                    k = int(self.pending_updates)
                    self.pending_updates -= k
                    for _ in range(k):
                        if announce_compile:
                            announce_compile = False
                            metrics = self._first_compiled_update(bar, batch_size, step)
                        else:
                            metrics = learner.update(buffer.sample(batch_size), step)
                        add_metrics(self._acc, metrics)
                        self._acc_count += 1
                    self.updates += k

                bar.update(n)
                if callbacks:
                    stop = _stops([c.on_step(self) for c in callbacks])
                if step // log_every > prev // log_every or step >= total:
                    scalars = self._log(bar, t_start, step_start)
                    if callbacks:
                        stop |= _stops([c.on_log(self, scalars) for c in callbacks])
                if ckpt_every and step // ckpt_every > prev // ckpt_every and step < total:
                    stop |= self._checkpoint()
                    if stop:
                        break  # the checkpoint just written is the final one
                if stop:
                    self._checkpoint()
                    break
            else:
                self._checkpoint()
            bar.close()  # the table below prints under a finished bar, not into it
            final_eval = self.final_evaluation() if tc.final_eval_episodes else None
        finally:
            bar.close()
            self.logger.close()
            if isinstance(env, GymVectorEnv):
                env.close()
        return TrainResult(self.run_dir, self.global_step, self.logger.episodes, self.updates,
                           self.last_checkpoint, self.logger.rollout_stats(),
                           stopped_early=stop and self.global_step < total,
                           final_eval=final_eval)
