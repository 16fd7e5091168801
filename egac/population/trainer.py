"""Population training as a Python API: K configs in, K solo-format run dirs out.

:func:`train_population` runs :class:`egac.trainer.Trainer`'s loop once for K members
that share everything but a few scalars (:data:`MEMBER_KEYS`): one env of K × n envs
(egac/population/env.py), one replay buffer with a member axis (buffer.py), one batched
update (learner.py). Each member writes in its own run dir what a solo run writes there —
TensorBoard scalars with the solo tags and ``episodes.csv`` (an :class:`egac.logger.Logger`
each), and checkpoints in the solo format (:func:`egac.checkpoint.save_checkpoint`) that
``resume=`` continues as a solo run and :func:`egac.evaluate.load_policy` loads. A member's
run equals its solo run to floating-point rounding, whatever K and its neighbours.

Not done yet (issue 12): the Hydra launcher (``hydra/launcher=population``) and its
grouping of a sweep into populations; failure isolation (a non-finite member stops the
whole population, with the solo run's message naming the member's run dir); resuming a
population (a member's checkpoint resumes as a *solo* run only); bf16 products; TD3 and
SAC members; per-member ``learning_starts``, ``hrlp`` mode or schedule (shared keys for
now); batched acting (each member acts with its own learner's ``act``, a Python loop).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from egac.checkpoint import checkpoint_path, config_differences, save_checkpoint
from egac.checks import ConfigError
from egac.config import Config, resolve_device, to_primitive, validate
from egac.logger import Logger, flatten_hparams
from egac.population.buffer import StackedReplayBuffer
from egac.population.env import make_population_env, member_env_state, members
from egac.population.learner import PopulationLearner
from egac.trainer import (
    HPARAM_SKIP,
    NonFiniteError,
    TrainResult,
    add_metrics,
    derive_seed,
    rng_state,
    seed_everything,
    set_rng_state,
)

log = logging.getLogger(__name__)

MEMBER_KEYS = ("seed", "algo.lr_actor", "algo.lr_critic", "algo.gamma", "algo.tau",
               "algo.noise_scale", "algo.encourager.theta_e", "algo.arc.eta_cap",
               "algo.arc.cutoff_step")
"""The config keys in which members of one population may differ."""


def _get(tree: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        tree = tree.get(part) if isinstance(tree, dict) else None
    return tree


def check_population(configs: Sequence[Config]) -> None:
    """Raise ``ConfigError("<key>: ...")`` naming the first key two members differ in that
    is not one of :data:`MEMBER_KEYS`, or a key a population does not support."""
    if not configs:
        raise ConfigError("configs: a population needs at least one member")
    trees = [to_primitive(c) for c in configs]
    for i, tree in enumerate(trees):
        if tree.get("resume"):
            raise ConfigError(f"resume: populations do not resume yet (member {i}: "
                              f"{tree['resume']}); resume the member as a solo run")
        bad = [k for k in config_differences(trees[0], tree) if k not in MEMBER_KEYS]
        if bad:
            key = bad[0]
            raise ConfigError(
                f"{key}: members of a population must share it (member 0: "
                f"{_get(trees[0], key)!r}, member {i}: {_get(tree, key)!r}); they may differ "
                f"only in {', '.join(MEMBER_KEYS)}")


def _seeded_rng_state(seed: int, device: torch.device) -> dict[str, Any]:
    """The global RNG state a solo run with ``seed`` holds: it seeds them and, with dropout
    off, never draws from them. A member's checkpoint carries it, so a solo resume goes on
    as the solo run would."""
    before = rng_state(device)
    seed_everything(seed)
    state = rng_state(device)
    set_rng_state(before)
    return state


class PopulationTrainer:
    """The solo trainer's loop (egac/trainer.py) for K members; see the module doc."""

    def __init__(self, configs: Sequence[Config], run_dirs: Sequence[str | Path],
                 impl: str = "bmm") -> None:
        self.cfgs = [validate(c) for c in configs]
        if len(run_dirs) != len(self.cfgs):
            raise ValueError(f"run_dirs: one per config, got {len(run_dirs)} for "
                             f"{len(self.cfgs)} configs")
        check_population(self.cfgs)
        self.k = len(self.cfgs)
        self.run_dirs = [Path(d) for d in run_dirs]
        cfg = self.cfgs[0]
        self.device = resolve_device(cfg.device)
        self.trees = [to_primitive(c) for c in self.cfgs]
        self.env = make_population_env(self.cfgs, self.device)
        self.n = cfg.env.num_envs
        self.learner = PopulationLearner(self.cfgs, self.env.obs_dim, self.env.act_dim,
                                         self.env.action_bound, self.device, impl)
        self.buffer = StackedReplayBuffer(cfg.algo.buffer_size, self.env.obs_dim,
                                          self.env.act_dim, self.device,
                                          [derive_seed(c.seed, 1) for c in self.cfgs])
        self.loggers = [
            Logger(d, self.n, {k: v for k, v in flatten_hparams(t).items()
                               if k not in HPARAM_SKIP}, cfg.train.stats_window)
            for d, t in zip(self.run_dirs, self.trees, strict=True)]
        self.global_step = 0
        self.updates = 0
        self.pending_updates = 0.0
        self._acc: dict[str, Tensor] = {}
        self._acc_count = 0
        self.last_checkpoints: list[Path | None] = [None] * self.k
        self.obs = members(self.env.reset(), self.k)

    # ------------------------------------------------------------------ checkpoints
    def member_state_dict(self, k: int) -> dict[str, Any]:
        """Member ``k``'s checkpoint state in :meth:`egac.trainer.Trainer.state_dict`'s format."""
        cfg = self.cfgs[k]
        return {
            "trainer": {"global_step": self.global_step, "updates": self.updates,
                        "pending_updates": self.pending_updates,
                        "obs": self.obs[k].clone(),
                        "metric_sums": {n: v[k].clone() for n, v in self._acc.items()},
                        "metric_count": self._acc_count},
            "learner": self.learner.member_state_dict(k),
            "env": member_env_state(self.env, self.k, k, cfg.seed),
            "buffer": self.buffer.member_state_dict(k) if cfg.train.save_buffer else None,
            "logger": self.loggers[k].state_dict(),
            "rng": _seeded_rng_state(cfg.seed, self.device),
        }

    def save(self) -> list[Path]:
        """Check for NaN/inf, then write every member's ``checkpoints/step_<global_step>.pt``."""
        self._check_finite()
        for k, (logger, cfg) in enumerate(zip(self.loggers, self.cfgs, strict=True)):
            logger.flush()
            meta = {"algo": cfg.algo.name, "obs_dim": self.env.obs_dim,
                    "act_dim": self.env.act_dim, "num_envs": self.n,
                    "global_step": self.global_step, "updates": self.updates,
                    "torch": str(torch.__version__)}
            self.last_checkpoints[k] = save_checkpoint(
                checkpoint_path(self.run_dirs[k], self.global_step), meta, self.trees[k],
                self.member_state_dict(k))
        return [p for p in self.last_checkpoints if p is not None]

    # ------------------------------------------------------------------ health and logs
    def _check_finite(self) -> list[dict[str, float]]:
        """Each member's mean update metrics since the last log (one sync); stop on NaN/inf
        in any member's metrics or parameters (the whole population, for now)."""
        means: list[dict[str, float]] = [{} for _ in range(self.k)]
        if self._acc:
            values = (torch.stack(list(self._acc.values())) / self._acc_count).T.tolist()
            means = [dict(zip(self._acc, v, strict=True)) for v in values]
        params = [*self.learner.params["actor"], *self.learner.params["critic"]]
        finite = torch.stack([p.flatten(1).isfinite().all(-1) for p in params]).all(0).tolist()
        for k in range(self.k):
            bad = [f"train/{n} ({v})" for n, v in means[k].items() if not np.isfinite(v)]
            if bad or not finite[k]:
                what = bad[0] if bad else "learner parameters"
                raise NonFiniteError(f"non-finite {what} at step {self.global_step} in "
                                     f"member {k} ({self.run_dirs[k]}): stopping the population")
        return means

    def _log(self, t_start: float, step_start: int) -> None:
        means = self._check_finite()
        self._acc, self._acc_count = {}, 0
        elapsed = time.perf_counter() - t_start
        for k, logger in enumerate(self.loggers):
            logger.flush_episodes()
            scalars: dict[str, float] = dict(logger.rollout_stats())
            scalars.update({f"train/{n}": v for n, v in means[k].items()})
            if self.updates:
                scalars["train/n_updates"] = float(self.updates)
            act = self.learner.act_metrics(k)
            if act:
                values = torch.stack([v.float() for v in act.values()]).tolist()
                scalars.update(zip(act, values, strict=True))
            # The population's rate, each member's share of it being the whole.
            scalars["time/fps"] = (self.global_step - step_start) / max(elapsed, 1e-9)
            scalars["time/episodes"] = float(logger.episodes)
            scalars["time/time_elapsed"] = logger.wall_time
            logger.log_scalars(self.global_step, scalars)

    # ------------------------------------------------------------------ the loop
    def train(self) -> list[TrainResult]:
        """Run to ``train.total_steps``, checkpointing every member at intervals and at the end."""
        cfg = self.cfgs[0]
        tc, env, buffer, learner, k = cfg.train, self.env, self.buffer, self.learner, self.k
        total, n = tc.total_steps, self.n
        log_every, ckpt_every = tc.log_interval, tc.checkpoint_interval
        learning_starts, batch_size = cfg.algo.learning_starts, cfg.algo.batch_size
        updates_per_iter = tc.updates_per_step * n
        shaping = [getattr(m, "transform_reward", None) for m in learner.members]
        step_start, t_start = self.global_step, time.perf_counter()
        obs = self.obs
        try:
            while self.global_step < total:
                action = learner.act(obs, self.global_step)
                out = env.step(action.reshape(k * n, -1))
                final_obs, reward = members(out.final_obs, k), members(out.reward, k)
                terminated = members(out.terminated, k)
                if any(f is not None for f in shaping):
                    reward = torch.stack([f(obs[i], final_obs[i], reward[i], terminated[i])
                                          if f is not None else reward[i]
                                          for i, f in enumerate(shaping)])
                buffer.add(obs, action, reward, final_obs, terminated)
                done = members(out.terminated | out.truncated, k)
                ret, length = members(out.episode_return, k), members(out.episode_length, k)
                success = members(out.success, k)
                prev = self.global_step
                self.global_step = step = prev + n
                for i, (m, logger) in enumerate(zip(learner.members, self.loggers, strict=True)):
                    m.on_episode_end(done[i])
                    logger.stage_episodes(step, done[i], ret[i], length[i], success[i])
                self.obs = obs = members(out.obs, k)

                if buffer.size >= learning_starts:
                    self.pending_updates += updates_per_iter
                    u = int(self.pending_updates)
                    self.pending_updates -= u
                    for _ in range(u):
                        metrics = learner.update(buffer.sample(batch_size), step)
                        add_metrics(self._acc, metrics)
                        self._acc_count += 1
                    self.updates += u

                if step // log_every > prev // log_every or step >= total:
                    self._log(t_start, step_start)
                if ckpt_every and step // ckpt_every > prev // ckpt_every and step < total:
                    self.save()
            self.save()
        finally:
            for logger in self.loggers:
                logger.close()
        return [TrainResult(d, self.global_step, lg.episodes, self.updates, p,
                            lg.rollout_stats())
                for d, lg, p in zip(self.run_dirs, self.loggers, self.last_checkpoints,
                                    strict=True)]


def train_population(configs: Sequence[Config], run_dirs: Sequence[str | Path],
                     impl: str = "bmm") -> list[TrainResult]:
    """Train K members (validated configs that differ only in :data:`MEMBER_KEYS`) as one
    population, member k into ``run_dirs[k]``; their results, in order."""
    return PopulationTrainer(configs, run_dirs, impl).train()
