"""Population training as a Python API: K configs in, K solo-format run dirs out.

:func:`train_population` runs :class:`egac.trainer.Trainer`'s loop once for K members
that share everything but a few scalars (:data:`MEMBER_KEYS`): one env of K × n envs
(egac/population/env.py), one replay buffer with a member axis (buffer.py), one batched
update (learner.py). Each member writes in its own run dir what a solo run writes there —
TensorBoard scalars with the solo tags and ``episodes.csv`` (an :class:`egac.logger.Logger`
each), checkpoints in the solo format (:func:`egac.checkpoint.save_checkpoint`) that
``resume=`` continues as a solo run and :func:`egac.evaluate.load_policy` loads, and the
final evaluation (``final_eval.csv``, ``eval/*``). A member's run equals its solo run to
floating-point rounding, whatever K and its neighbours:

- per-member warm-up: member k takes updates once the buffer holds its own
  ``algo.learning_starts`` transitions, with its own pending-update count, as its solo
  run does; until then it is masked out of the batched update (learner.py);
- failures stay local: a member whose update metrics or learner state go non-finite (the
  check runs where the solo trainer's does: at each log interval and before each
  checkpoint, one host sync for all members) is frozen — masked out of every later
  update, its envs stepped with zero actions, nothing of it logged or checkpointed any
  more, its logger closed — and its result is the :class:`~egac.trainer.NonFiniteError`
  its solo run would raise, prefixed with its run dir. The others go on unchanged;
- resume: members whose ``resume`` is their own run dir continue together from the
  newest step at which every one of them has an intact checkpoint
  (:func:`resume_checkpoints`); members already at ``train.total_steps`` are not trained
  again, and fresh members among resumed ones train as a population of their own.

The Hydra launcher (``hydra/launcher=population``, egac/population/sweep.py) groups a
sweep into populations, splits those over ``max_members`` or a memory budget, and calls
:func:`train_population`; TD3 and SAC members live in td3.py and sac.py, bf16 products
follow ``algo.precision``. Not done yet (issue 12): callbacks (the solo trainer's
``on_step``/``on_log``/``on_checkpoint``); populations of gymnasium envs.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import Tensor

from egac.algos.functional import precision_warning
from egac.checkpoint import (
    CheckpointError,
    check_compatible,
    checkpoint_path,
    checkpoint_step,
    checkpoints_newest_first,
    config_differences,
    load_checkpoint,
    save_checkpoint,
)
from egac.checks import ConfigError
from egac.config import Config, resolve_device, to_primitive, validate
from egac.heap import check_retain_heap, retain_heap_scope
from egac.logger import Logger, flatten_hparams
from egac.numerics import check_flush_denormal, flush_denormal_scope
from egac.population.buffer import StackedReplayBuffer
from egac.population.env import (
    join_members,
    load_member_env_states,
    make_population_env,
    member_env_state,
    member_rows,
    members,
)
from egac.population.sac import make_population_learner
from egac.trainer import (
    EVAL_COLUMNS,
    HPARAM_SKIP,
    RESUMABLE_CHANGES,
    NonFiniteError,
    TrainResult,
    add_metrics,
    check_writable,
    derive_seed,
    final_evaluation,
    float_tensors,
    refuse_used_run_dir,
    rng_state,
    seed_everything,
    set_rng_state,
    stop_message,
)

log = logging.getLogger(__name__)

MEMBER_KEYS = ("seed", "algo.lr_actor", "algo.lr_critic", "algo.gamma", "algo.tau",
               "algo.learning_starts", "algo.noise", "algo.noise_scale",
               "algo.encourager.theta_e", "algo.arc.eta_cap", "algo.arc.cutoff_step",
               "algo.arc.schedule", "algo.hrlp.mode", "algo.hrlp.progress_gain",
               "algo.hrlp.regress_gain", "algo.hrlp.potential_scale",
               # the other guides' (egac/algos/guided.py), per member in its guide object
               "algo.residual.random_warmup", "algo.jsrl.h0", "algo.jsrl.stages",
               "algo.jsrl.window", "algo.jsrl.tolerance", "algo.demos.steps",
               # SAC's, per member in egac/population/sac.py (tests/test_population_sac.py)
               "algo.lr_ent_coef", "algo.target_entropy", "algo.ent_coef_init")
"""The config keys in which members of one population may differ (and ``resume``, each
member's own run dir)."""


def _get(tree: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        tree = tree.get(part) if isinstance(tree, dict) else None
    return tree


def check_population(configs: Sequence[Config]) -> None:
    """Raise ``ConfigError("<key>: ...")`` naming the first key two members differ in that
    is not one of :data:`MEMBER_KEYS` (or ``resume``), or a key a population does not
    support."""
    if not configs:
        raise ConfigError("configs: a population needs at least one member")
    if configs[0].env.kind != "ara":
        raise ConfigError(f"env.kind: a population trains on the ARA's batched simulator "
                          f"only, got {configs[0].env.kind!r} (run gym envs as solo runs)")
    trees = [to_primitive(c) for c in configs]
    for i, tree in enumerate(trees):
        bad = [k for k in config_differences(trees[0], tree)
               if k not in MEMBER_KEYS and k != "resume"]
        if bad:
            key = bad[0]
            raise ConfigError(
                f"{key}: members of a population must share it (member 0: "
                f"{_get(trees[0], key)!r}, member {i}: {_get(tree, key)!r}); they may differ "
                f"only in {', '.join(MEMBER_KEYS)}")


def resume_checkpoints(configs: Sequence[Config], run_dirs: Sequence[Path]
                       ) -> list[dict[str, Any]]:
    """The checkpoint each member continues from, loaded and checked.

    A member whose newest intact checkpoint is at ``train.total_steps`` or beyond is done:
    that checkpoint. The others continue together, from the newest step at which every one
    of them has an intact checkpoint (a damaged one sends them all one step further back,
    with a warning). Raises ``ConfigError("resume: ...")`` for a ``resume`` that is not
    the member's own run dir (a population resumes in place), for a run dir without an
    intact checkpoint, and for members with no checkpoint step in common, naming which
    member lacks which step.
    """
    for k, (cfg, d) in enumerate(zip(configs, run_dirs, strict=True)):
        if Path(cfg.resume).expanduser().resolve() != Path(d).resolve():
            raise ConfigError(f"resume: member {k} resumes {cfg.resume}, not its own run dir "
                              f"{d}; a population resumes each member in place")
    newest: list[dict[str, Any]] = []
    for k, d in enumerate(run_dirs):
        try:
            newest.append(load_checkpoint(d))
        except CheckpointError as e:
            raise ConfigError(f"resume: member {k} cannot resume: {e}") from None
    total = configs[0].train.total_steps
    todo = [k for k, c in enumerate(newest) if int(c["meta"]["global_step"]) < total]
    out = list(newest)
    if not todo:
        return out
    steps = {k: [checkpoint_step(p) for p in checkpoints_newest_first(run_dirs[k])] for k in todo}
    common = sorted(set.intersection(*(set(s) for s in steps.values())), reverse=True)
    for step in common:
        try:
            found = {k: newest[k] if int(newest[k]["meta"]["global_step"]) == step
                     else load_checkpoint(checkpoint_path(run_dirs[k], step)) for k in todo}
        except CheckpointError as e:
            log.warning("%s; the population resumes from an earlier common step", e)
            continue
        for k in todo:
            if steps[k][0] > step:
                log.warning("member %d (%s) resumes from step %d, not its newest checkpoint "
                            "(step %d): the newest step every member has", k, run_dirs[k],
                            step, steps[k][0])
            out[k] = found[k]
        return out
    first = todo[0]
    lacks = []
    for step in steps[first]:
        k = next((k for k in todo if step not in steps[k]), None)
        lacks.append(f"member {k} ({run_dirs[k]}) lacks step {step}" if k is not None
                     else f"step {step} is damaged in some member")
    raise ConfigError(f"resume: the members have no intact checkpoint at a common step: "
                      f"member {first} has steps {', '.join(map(str, steps[first]))}; "
                      f"{'; '.join(lacks)}")


def _finished_result(run_dir: Path, ckpt: dict[str, Any]) -> TrainResult:
    """The result of a member whose checkpoint is at ``train.total_steps`` already: what
    its run left (``final_eval.csv`` read back when there is one)."""
    state = ckpt["state"]
    window = state["logger"]["window"]
    stats = {}
    if window:
        for i, name in enumerate(("ep_rew_mean", "ep_len_mean", "success_rate")):
            stats[f"rollout/{name}"] = sum(float(x[i]) for x in window) / len(window)
    final_eval = None
    if (run_dir / "final_eval.csv").exists():
        table = pd.read_csv(run_dir / "final_eval.csv")
        final_eval = {row["policy"]: {key: float(row[col]) for key, col, _ in EVAL_COLUMNS}
                      for _, row in table.iterrows()}
    return TrainResult(run_dir, int(state["trainer"]["global_step"]),
                       int(state["logger"]["episodes"]), int(state["trainer"]["updates"]),
                       Path(ckpt["path"]), stats, final_eval=final_eval)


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
    """The solo trainer's loop (egac/trainer.py) for K members; see the module doc.

    Args:
        configs, run_dirs, impl: as :func:`train_population`.
        checkpoints: the checkpoint each member continues from (:func:`resume_checkpoints`,
            found here when the configs set ``resume`` and this is ``None``); none may be
            at ``train.total_steps`` already (:func:`train_population` leaves those out).

    Per member (index k): ``updates[k]``, ``pending_updates[k]`` and the metric count of
    its own warm-up; ``failures[k]`` its :class:`NonFiniteError` once it is frozen.
    """

    def __init__(self, configs: Sequence[Config], run_dirs: Sequence[str | Path],
                 impl: str = "bmm",
                 checkpoints: Sequence[dict[str, Any]] | None = None) -> None:
        self.cfgs = [validate(c) for c in configs]
        if len(run_dirs) != len(self.cfgs):
            raise ValueError(f"run_dirs: one per config, got {len(run_dirs)} for "
                             f"{len(self.cfgs)} configs")
        check_population(self.cfgs)
        resumes = [bool(c.resume) for c in self.cfgs]
        if any(resumes) and not all(resumes):
            i, j = resumes.index(True), resumes.index(False)
            raise ConfigError(f"resume: member {i} resumes ({self.cfgs[i].resume}), member {j} "
                              "does not; one population trains from one global step "
                              "(train_population trains such members as two populations)")
        self.k = k = len(self.cfgs)
        self.run_dirs = [Path(d) for d in run_dirs]
        cfg = self.cfgs[0]
        if checkpoints is None and cfg.resume:
            checkpoints = resume_checkpoints(self.cfgs, self.run_dirs)
        if checkpoints is None:
            for d in self.run_dirs:
                refuse_used_run_dir(d)
        else:
            for i, ckpt in enumerate(checkpoints):
                step = int(ckpt["meta"]["global_step"])
                if step >= cfg.train.total_steps:
                    raise CheckpointError(
                        f"checkpoint {ckpt['path']} (member {i}) is at step {step}, "
                        f"train.total_steps={cfg.train.total_steps}: nothing left to train; "
                        "train_population returns such members' results without training")
        for d in self.run_dirs:
            check_writable(d)
        self.device = resolve_device(cfg.device)
        check_flush_denormal(cfg.flush_denormal)  # shared by all (check_population)
        check_retain_heap(cfg.retain_heap)
        slow = precision_warning(cfg.algo.precision, self.device)  # shared too
        if slow:
            log.warning(slow)
        self.trees = [to_primitive(c) for c in self.cfgs]
        self.env = make_population_env(self.cfgs, self.device)
        self.n = cfg.env.num_envs
        self.learner = make_population_learner(self.cfgs, self.env.obs_dim,
                                               self.env.act_dim, self.env.action_bound,
                                               self.device, impl)
        self.buffer = StackedReplayBuffer(cfg.algo.buffer_size, self.env.obs_dim,
                                          self.env.act_dim, self.device,
                                          [derive_seed(c.seed, 1) for c in self.cfgs])
        # The buffer size from which each member updates: its learner's (a guide's: the
        # demos guide waits for its demonstrations), else algo.learning_starts, as solo.
        self.learning_starts = [getattr(m, "learning_starts", c.algo.learning_starts)
                                for m, c in zip(self.learner.members, self.cfgs, strict=True)]
        self.global_step = 0
        self.updates = [0] * k
        self.pending_updates = [0.0] * k
        self._acc: dict[str, Tensor] = {}
        """Update metrics summed since the last log, ``(K,)`` each (0 where inactive)."""
        self._acc_count = [0] * k
        self.last_checkpoints: list[Path | None] = [None] * k
        self.failures: list[NonFiniteError | None] = [None] * k
        self._obs_batch = self.env.reset()
        """The env batch ``(K·n, obs_dim)`` that ``obs`` views by member."""
        self.obs = members(self._obs_batch, k)
        if checkpoints is not None:
            self._resume(checkpoints)
        resume_step = self.global_step if checkpoints is not None else None
        self.loggers = [
            Logger(d, self.n, {key: v for key, v in flatten_hparams(t).items()
                               if key not in HPARAM_SKIP}, cfg.train.stats_window,
                   resume_step=resume_step)
            for d, t in zip(self.run_dirs, self.trees, strict=True)]
        if checkpoints is not None:
            for logger, ckpt in zip(self.loggers, checkpoints, strict=True):
                logger.load_state_dict(ckpt["state"]["logger"])
        self._closed = [False] * k

    @property
    def live(self) -> list[bool]:
        """Members not frozen by a failure."""
        return [f is None for f in self.failures]

    # ------------------------------------------------------------------ checkpoints
    def member_state_dict(self, k: int) -> dict[str, Any]:
        """Member ``k``'s checkpoint state in :meth:`egac.trainer.Trainer.state_dict`'s format."""
        cfg = self.cfgs[k]
        count = self._acc_count[k]
        return {
            "trainer": {"global_step": self.global_step, "updates": self.updates[k],
                        "pending_updates": self.pending_updates[k],
                        "obs": member_rows(self._obs_batch, self.k, k),
                        # A solo run's sums are empty when it has not updated since its
                        # last log; this member's (K,) slot then only holds zeros.
                        "metric_sums": ({n: v[k].clone() for n, v in self._acc.items()}
                                        if count else {}),
                        "metric_count": count},
            "learner": self.learner.member_state_dict(k),
            "env": member_env_state(self.env, self.k, k, cfg.seed),
            "buffer": self.buffer.member_state_dict(k) if cfg.train.save_buffer else None,
            "logger": self.loggers[k].state_dict(),
            "rng": _seeded_rng_state(cfg.seed, self.device),
        }

    def save(self) -> list[Path]:
        """Check for NaN/inf (freezing members that fail), then write every live member's
        ``checkpoints/step_<global_step>.pt``; the paths written."""
        self._check_finite()
        written = []
        for k, (logger, cfg) in enumerate(zip(self.loggers, self.cfgs, strict=True)):
            if self.failures[k] is not None:
                continue  # its last good checkpoint stays the last one
            logger.flush()
            meta = {"algo": cfg.algo.name, "obs_dim": self.env.obs_dim,
                    "act_dim": self.env.act_dim, "num_envs": self.n,
                    "global_step": self.global_step, "updates": self.updates[k],
                    "torch": str(torch.__version__)}
            self.last_checkpoints[k] = save_checkpoint(
                checkpoint_path(self.run_dirs[k], self.global_step), meta, self.trees[k],
                self.member_state_dict(k))
            written.append(self.last_checkpoints[k])
        return written

    def _resume(self, checkpoints: Sequence[dict[str, Any]]) -> None:
        """Every member's state from its checkpoint (:meth:`egac.trainer.Trainer._resume`'s
        checks, member by member); all are at the same global step."""
        steps = {int(c["state"]["trainer"]["global_step"]) for c in checkpoints}
        if len(steps) != 1:
            raise CheckpointError(f"checkpoints: members must resume from one global step, "
                                  f"got steps {sorted(steps)}")
        expected = {"algo": self.cfgs[0].algo.name, "obs_dim": self.env.obs_dim,
                    "act_dim": self.env.act_dim, "num_envs": self.n}
        states = [c["state"] for c in checkpoints]
        with_buffer = all(s.get("buffer") is not None for s in states)
        for k, (ckpt, state) in enumerate(zip(checkpoints, states, strict=True)):
            path = ckpt["path"]
            check_compatible(ckpt, expected)
            changed = [key for key in config_differences(ckpt["config"], self.trees[k])
                       if key not in RESUMABLE_CHANGES]
            if changed:
                log.warning("resuming %s with a changed config: %s", path, ", ".join(changed))
            parts = [("learner", lambda sd, k=k: self.learner.load_member_state_dict(k, sd))]
            if with_buffer:
                parts.append(("buffer",
                              lambda sd, k=k: self.buffer.load_member_state_dict(k, sd)))
            for name, load in parts:
                try:
                    load(state[name])
                except (KeyError, ValueError, RuntimeError, TypeError) as e:
                    raise CheckpointError(f"checkpoint {path}: its {name} state does not fit "
                                          f"this population: {type(e).__name__}: {e}") from None
        if not with_buffer:
            log.warning("the members' checkpoints hold no replay buffer (written with "
                        "train.save_buffer=false): the buffer refills to algo.learning_starts "
                        "before updates resume, so the runs will not match uninterrupted ones")
        try:
            load_member_env_states(self.env, [s["env"] for s in states])
            trainers = [s["trainer"] for s in states]
            self.global_step = steps.pop()
            self.updates = [int(t["updates"]) for t in trainers]
            self.pending_updates = [float(t["pending_updates"]) for t in trainers]
            self._obs_batch = join_members([t["obs"].to(self.device) for t in trainers])
            self.obs = members(self._obs_batch, self.k)
            self._acc_count = [int(t["metric_count"]) for t in trainers]
            names = list(dict.fromkeys(n for t in trainers for n in t["metric_sums"]))
            zero = torch.zeros((), device=self.device)
            self._acc = {n: torch.stack([t["metric_sums"].get(n, zero).to(self.device)
                                         for t in trainers]) for n in names}
        except (KeyError, ValueError, RuntimeError, TypeError, AttributeError) as e:
            raise CheckpointError(f"checkpoints {', '.join(c['path'] for c in checkpoints)}: "
                                  f"incomplete env or trainer state ({type(e).__name__}: {e})"
                                  ) from None
        self.last_checkpoints = [Path(c["path"]) for c in checkpoints]
        log.info("resumed %d members at step %d", self.k, self.global_step)

    # ------------------------------------------------------------------ health and logs
    def _stacked_state(self) -> list[Tensor]:
        """Every stacked float tensor of the learner (``(K, ...)``): parameters, targets and
        Adam moments, what a solo run's check reads of its learner."""
        lr = self.learner
        return [t for net in ("actor", "critic")
                for t in (*lr.params[net], *lr.targets[net], *lr.exp_avg[net],
                          *lr.exp_avg_sq[net])]

    def _check_finite(self) -> list[dict[str, float]]:
        """Each member's mean update metrics since the last log, read back together with
        whether its learner state is finite (one sync for all members); a live member with
        NaN/inf in either is frozen (:meth:`_fail`) with its solo run's message."""
        live = self.live
        if not any(live):
            return [{} for _ in range(self.k)]
        finite = torch.stack([t.flatten(1).isfinite().all(-1)
                              for t in self._stacked_state()]).all(0)
        rows = [finite.float()]
        if self._acc:
            # In float32 on the device, as the solo trainer divides its sums.
            count = torch.tensor([max(c, 1) for c in self._acc_count], dtype=torch.float32,
                                 device=self.device)
            rows += [v / count for v in self._acc.values()]
        values = torch.stack(rows).T.tolist()  # (K, 1 + metrics)
        means: list[dict[str, float]] = []
        for k, (row, alive) in enumerate(zip(values, live, strict=True)):
            m = (dict(zip(self._acc, row[1:], strict=True))
                 if self._acc_count[k] else {})
            means.append(m)
            if not alive:
                continue
            bad = [f"non-finite train/{n} ({v})" for n, v in m.items() if not np.isfinite(v)]
            if not bad and not row[0]:
                tensors = float_tensors(self.learner.member_state_dict(k), "learner")
                name = next((n for n, t in tensors if not bool(t.isfinite().all())),
                            "learner state")
                bad = [f"non-finite values in {name}"]
            if bad:
                self._fail(k, bad[0])
        return means

    def _fail(self, k: int, what: str) -> None:
        """Freeze member ``k``: its outcome is the solo run's :class:`NonFiniteError`; its
        logger is flushed (the episodes up to this step, as a solo run's) and closed."""
        msg = stop_message(what, self.global_step, self.last_checkpoints[k])
        self.failures[k] = NonFiniteError(f"{self.run_dirs[k]}: {msg}")
        log.error("member %d: %s", k, self.failures[k])
        self._close(k)

    def _close(self, k: int) -> None:
        if not self._closed[k]:
            self._closed[k] = True
            self.loggers[k].close()

    def _log(self, t_start: float, step_start: int) -> None:
        means = self._check_finite()
        self._acc, self._acc_count = {}, [0] * self.k
        elapsed = time.perf_counter() - t_start
        for k, logger in enumerate(self.loggers):
            if self.failures[k] is not None:
                continue
            logger.flush_episodes()
            scalars: dict[str, float] = dict(logger.rollout_stats())
            scalars.update({f"train/{n}": v for n, v in means[k].items()})
            if self.updates[k]:
                scalars["train/n_updates"] = float(self.updates[k])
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
    def _updates_due(self) -> list[int]:
        """How many updates each member takes after this env step: its solo run's
        ``updates_per_step · num_envs`` per step once the buffer holds its own
        ``algo.learning_starts``, the fraction carried over member by member."""
        per_iter = self.cfgs[0].train.updates_per_step * self.n
        due = [0] * self.k
        for k, alive in enumerate(self.live):
            if alive and self.buffer.size >= self.learning_starts[k]:
                self.pending_updates[k] += per_iter
                due[k] = int(self.pending_updates[k])
                self.pending_updates[k] -= due[k]
        return due

    def train(self) -> list[TrainResult | NonFiniteError]:
        """Run to ``train.total_steps``, checkpointing every live member at intervals and at
        the end, then evaluate each (``train.final_eval_episodes``); one result per member,
        in order (a frozen member's is its :class:`NonFiniteError`, not raised). Computes
        under the members' ``flush_denormal`` and leaves the process's float mode as it
        found it (egac/numerics.py); allocates under their ``retain_heap``
        (egac/heap.py)."""
        with (flush_denormal_scope(self.cfgs[0].flush_denormal),
              retain_heap_scope(self.cfgs[0].retain_heap)):
            return self._train()

    def _train(self) -> list[TrainResult | NonFiniteError]:
        cfg = self.cfgs[0]
        tc, env, buffer, learner, k = cfg.train, self.env, self.buffer, self.learner, self.k
        total, n = tc.total_steps, self.n
        log_every, ckpt_every = tc.log_interval, tc.checkpoint_interval
        batch_size = cfg.algo.batch_size
        shaping = [getattr(m, "transform_reward", None) for m in learner.members]
        storing = [getattr(m, "stored_action", None) for m in learner.members]
        step_start, t_start = self.global_step, time.perf_counter()
        obs = self.obs
        evals: list[dict[str, dict[str, float]] | None] = [None] * k
        try:
            while self.global_step < total and any(self.live):
                live = self.live
                action = learner.act(obs, self.global_step, live)
                out = env.step(action.reshape(k * n, -1))
                final_obs, reward = members(out.final_obs, k), members(out.reward, k)
                terminated = members(out.terminated, k)
                if any(f is not None for f in shaping):
                    reward = torch.stack([f(obs[i], final_obs[i], reward[i], terminated[i])
                                          if f is not None and live[i] else reward[i]
                                          for i, f in enumerate(shaping)])
                if any(f is not None for f in storing):  # a residual guide stores its r
                    action = torch.stack([f(action[i]) if f is not None and live[i]
                                          else action[i] for i, f in enumerate(storing)])
                buffer.add(obs, action, reward, final_obs, terminated)
                done = members(out.terminated | out.truncated, k)
                ret, length = members(out.episode_return, k), members(out.episode_length, k)
                success = members(out.success, k)
                prev = self.global_step
                self.global_step = step = prev + n
                for i, (m, logger) in enumerate(zip(learner.members, self.loggers, strict=True)):
                    if live[i]:
                        m.on_episode_end(done[i])
                        logger.stage_episodes(step, done[i], ret[i], length[i], success[i])
                self._obs_batch = out.obs
                self.obs = obs = members(out.obs, k)

                due = self._updates_due()
                for j in range(max(due)):
                    active = [d > j for d in due]
                    metrics = learner.update(buffer.sample(batch_size, active), step, active)
                    add_metrics(self._acc, metrics)
                for i, d in enumerate(due):
                    self._acc_count[i] += d
                    self.updates[i] += d

                if step // log_every > prev // log_every or step >= total:
                    self._log(t_start, step_start)
                if ckpt_every and step // ckpt_every > prev // ckpt_every and step < total:
                    self.save()
            if any(self.live):
                self.save()
            if tc.final_eval_episodes:
                for i, alive in enumerate(self.live):
                    if alive:
                        evals[i] = final_evaluation(self.cfgs[i], learner.members[i],
                                                    self.global_step, self.run_dirs[i],
                                                    self.loggers[i], self.device)
        finally:
            for i in range(k):
                self._close(i)
        return [self.failures[i] if self.failures[i] is not None
                else TrainResult(self.run_dirs[i], self.global_step, self.loggers[i].episodes,
                                 self.updates[i], self.last_checkpoints[i],
                                 self.loggers[i].rollout_stats(), final_eval=evals[i])
                for i in range(k)]


def train_population(configs: Sequence[Config], run_dirs: Sequence[str | Path],
                     impl: str = "bmm") -> list[TrainResult | NonFiniteError]:
    """Train K members as one population, member k into ``run_dirs[k]``.

    Args:
        configs: validated configs that differ only in :data:`MEMBER_KEYS` (and
            ``resume``): ``ConfigError`` naming the key otherwise.
        run_dirs: one run dir per member: a fresh one, or, for a member whose ``resume``
            is its own run dir, the one it continues in (:func:`resume_checkpoints`).
        impl: the batched update, ``"bmm"`` or ``"vmap"`` (egac/population/learner.py).

    Returns one entry per member, in order: its :class:`~egac.trainer.TrainResult`, or, for
    a member that went non-finite, the :class:`~egac.trainer.NonFiniteError` its solo run
    would have raised (prefixed with its run dir; returned, not raised, also when every
    member failed). Resumed members already at ``train.total_steps`` are not trained
    again: their result is read from their last checkpoint and ``final_eval.csv``. Fresh
    and resumed members (a sweep re-run after some of its jobs had started) train as two
    populations, one after the other: one population runs from one global step. A resume
    that cannot work (:func:`resume_checkpoints`) raises before anything is written.
    """
    cfgs = [validate(c) for c in configs]
    dirs = [Path(d) for d in run_dirs]
    if len(dirs) != len(cfgs):
        raise ValueError(f"run_dirs: one per config, got {len(dirs)} for {len(cfgs)} configs")
    check_population(cfgs)
    resumed = [k for k, c in enumerate(cfgs) if c.resume]
    fresh = [k for k, c in enumerate(cfgs) if not c.resume]
    results: list[TrainResult | NonFiniteError | None] = [None] * len(cfgs)
    ckpts = resume_checkpoints([cfgs[k] for k in resumed], [dirs[k] for k in resumed]
                               ) if resumed else []
    total = cfgs[0].train.total_steps
    todo = []
    for k, ckpt in zip(resumed, ckpts, strict=True):
        if int(ckpt["meta"]["global_step"]) >= total:
            results[k] = _finished_result(dirs[k], ckpt)
        else:
            todo.append((k, ckpt))
    for group, checkpoints in ((fresh, None), ([k for k, _ in todo], [c for _, c in todo])):
        if group:
            trained = PopulationTrainer([cfgs[k] for k in group], [dirs[k] for k in group],
                                        impl, checkpoints).train()
            for k, r in zip(group, trained, strict=True):
                results[k] = r
    return results  # type: ignore[return-value]
