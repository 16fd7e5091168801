"""Tracking evaluation (Exp. 1 and 2, Fig. 12-20): ``python -m egac.evaluate checkpoints=...``.

Each checkpoint's learner is rebuilt from the config stored in the checkpoint itself (the
run's own ``algo`` and ``env``: the arm it was trained on), its weights are loaded, and its
deterministic policy (``act(..., explore=False)``: no noise, no guide, so Eg-ac runs its
actor alone) tracks one floating target for one long episode:

- ``experiment_kind=exp1``: the spatial spiral with the drone body swaying under wind
  (``target.kind=spiral``, ``disturbance.kind=base_sway``), Fig. 12-15;
- ``experiment_kind=exp2``: the planar arc with a stationary base (``planar_arc``,
  ``none``), Fig. 16-19.

Every checkpoint tracks the same trajectory: one env with ``num_envs=1`` and the
evaluation ``seed``, which fixes the arm's start, the target path and the sway phases.
The episode never ends early (``env.terminate_on_success=false``) and lasts ``steps``
control steps, or ``seconds``, or by default the whole trajectory (three spiral turns; one
sweep of the arc there and back). Each policy call is timed on its own (Fig. 20: the
single-step computation time of acting), after ``warmup_acts`` untimed calls.

Outputs in ``out_dir`` (default: Hydra's run directory, ``outputs/eval/<date>/<time>``):

- ``<label>/trajectory.csv``: one row per control step k = 0..steps, the state at
  t = k·dt (body frame, metres) and the action taken there (empty on the last row); the
  columns are :data:`TRAJECTORY_COLUMNS`;
- ``<label>/events.out.tfevents.*``: ``eval/error``, ``eval/ee_speed``, ``eval/act_time_us``
  per step and the summary as ``eval/<name>`` (``tensorboard --logdir <out_dir>``);
- ``summary.csv``: one row per checkpoint, the columns :data:`SUMMARY_COLUMNS`;
- ``failed.csv``: where some checkpoints could not be loaded (a damaged run of a sweep),
  each one with the reason (:data:`FAILED_COLUMNS`); the others are evaluated all the same,
  and the command exits with status 1.

Error statistics are taken over the states after the first action (t = dt..T): mean,
max and final error; ``steady_state_*`` over the last ``steady_state_fraction`` of the
rollout (the start is a random reach toward the path, not tracking); ``settling_time_s`` is
the first time after which the error stays within ``env.success_threshold`` to the end.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import pandas as pd
import torch
import yaml
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import to_absolute_path
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from egac.algos.base import Learner
from egac.checkpoint import (
    CHECKPOINT_DIR,
    CheckpointError,
    check_compatible,
    latest_checkpoint,
    load_checkpoint,
)
from egac.checks import ConfigError, check, check_finite
from egac.config import (
    ALGOS,
    Config,
    check_known_keys,
    make_learner,
    resolve_device,
    resolve_threads,
    validate,
)
from egac.sim.config import DisturbanceConfig, TargetConfig
from egac.sim.env import ACT_DIM, ARAEnv
from egac.sim.obs import OBS_DIM, arm_position, arm_velocity, target_position
from egac.sim.targets import SPIRAL_TURNS

log = logging.getLogger("egac.evaluate")

TRAJECTORY_COLUMNS = (
    "step", "time",
    "ee_x", "ee_y", "ee_z", "target_x", "target_y", "target_z", "error",
    "ee_vx", "ee_vy", "ee_vz", "ee_speed", "target_vx", "target_vy", "target_vz",
    "action_x", "action_y", "action_z", "act_time_us", "env_step_time_us",
)
"""``<label>/trajectory.csv``: time [s]; end-effector and target position, their error
‖p_t − p_a‖ [m]; end-effector velocity J(q)q̇ and speed [m/s]; target velocity (central
differences of its path) [m/s]; the action taken at this state [m]; the wall time of the
policy call that chose it and of the env step that executed it [µs]."""

SUMMARY_COLUMNS = (
    "label", "algo", "checkpoint", "run_dir", "train_step", "train_seed",
    "experiment_kind", "target", "disturbance", "eval_seed", "steps", "control_dt",
    "duration_s", "mean_error", "steady_state_error", "steady_state_max_error", "max_error",
    "final_error", "settling_time_s", "act_time_mean_us", "act_time_median_us",
    "act_time_p95_us", "env_step_time_mean_us", "device",
)
"""``summary.csv``: one row per evaluated checkpoint (errors in metres, times in µs)."""


FAILED_COLUMNS = ("checkpoint", "reason")
"""``failed.csv``, written only when some checkpoints could not be evaluated."""


class PartialEvaluationError(CheckpointError):
    """Some checkpoints could not be loaded; the others were evaluated and written.

    ``summary`` is the table of the evaluated ones (also in ``summary.csv``), ``failures``
    the ``(checkpoint, reason)`` of each one left out (also in ``failed.csv``).
    """

    def __init__(self, summary: pd.DataFrame, failures: list[tuple[Path, str]]) -> None:
        self.summary, self.failures = summary, failures
        super().__init__(f"{len(failures)} of {len(failures) + len(summary)} checkpoints "
                         f"could not be evaluated (the other {len(summary)} are in "
                         "summary.csv, these in failed.csv): "
                         + "; ".join(reason for _, reason in failures))


# ------------------------------------------------------------------------------ config
@dataclass
class ExperimentPreset:
    """The target and disturbance kinds one of the paper's experiments pairs."""

    target: str = MISSING
    disturbance: str = MISSING


@dataclass
class EvalConfig:
    """A tracking evaluation: ``python -m egac.evaluate checkpoints=<path>[,...]``."""

    checkpoints: Any = MISSING
    """Checkpoint files, run directories (their latest checkpoint) or sweep directories
    (every run below them): one path or a list."""
    labels: list[str] | None = None
    """Names of the evaluated policies, one per checkpoint found (default: the algorithm,
    plus what tells runs of one algorithm apart)."""
    experiment_kind: str = "exp1"
    """exp1 (spiral, base sway) or exp2 (planar arc, stationary base): a key of
    ``experiments``. ``target.*`` / ``disturbance.*`` override any part of it."""
    experiments: dict[str, ExperimentPreset] = field(default_factory=lambda: {
        "exp1": ExperimentPreset(target="spiral", disturbance="base_sway"),  # Fig. 12-15
        "exp2": ExperimentPreset(target="planar_arc", disturbance="none"),  # Fig. 16-19
    })
    """The presets ``experiment_kind`` chooses from; conf/evaluate.yaml sets ``target.kind``
    and ``disturbance.kind`` from the chosen one."""
    target: TargetConfig = field(default_factory=TargetConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    steps: int | None = None
    """Control steps to track; null: ``seconds``, else the whole trajectory."""
    seconds: float | None = None
    """Seconds to track (rounded to control steps); null: ``steps``, else the trajectory
    (three spiral turns, 37.7 s; one arc sweep there and back, 19.7 s)."""
    seed: int = 0
    """Evaluation env seed: the arm's start and the sway phases (same for every checkpoint)."""
    steady_state_fraction: float = 0.5
    """``steady_state_*`` statistics cover this last fraction of the rollout."""
    warmup_acts: int = 10
    """Untimed policy calls before the rollout, so one-off set-up costs stay out of Fig. 20."""
    device: str = "cpu"
    """Where the policy and the env run; cpu times acting as the paper did (i5 CPU)."""
    threads: int = 1
    """torch intra-op threads (0: $OMP_NUM_THREADS, else all cores)."""
    tensorboard: bool = True
    """Also write ``eval/*`` scalars per checkpoint for TensorBoard."""
    out_dir: str | None = None
    """Where the CSVs go; null: Hydra's run directory."""


ConfigStore.instance().store(name="evaluate_schema", node=EvalConfig)


def validate_eval(cfg: DictConfig) -> EvalConfig:
    """Check a composed ``evaluate`` config; :class:`ConfigError` names the key."""
    if OmegaConf.is_missing(cfg, "checkpoints"):
        raise ConfigError("checkpoints: missing; give checkpoint files, run directories or a "
                          "sweep directory, e.g. python -m egac.evaluate "
                          "checkpoints=multirun/2025-01-01/12-00-00")
    # First: target.kind and disturbance.kind are interpolated from the chosen preset.
    kinds = list(cfg.experiments)
    check(cfg.experiment_kind in kinds, "experiment_kind",
          f"must be one of {', '.join(kinds)}, got {cfg.experiment_kind!r}")
    check_known_keys(cfg, EvalConfig)
    try:
        obj: EvalConfig = OmegaConf.to_object(cfg)  # type: ignore[assignment]
    except OmegaConfBaseException as e:
        raise ConfigError(f"{getattr(e, 'full_key', '') or 'config'}: {e}") from None
    check_finite(obj)
    obj.target.validate("target")
    obj.disturbance.validate("disturbance")
    ckpts = obj.checkpoints
    if isinstance(ckpts, str):
        obj.checkpoints = ckpts = [ckpts]
    check(isinstance(ckpts, list) and len(ckpts) > 0
          and all(isinstance(p, str) and p for p in ckpts), "checkpoints",
          f"must be a path or a non-empty list of paths, got {ckpts!r}")
    check(obj.steps is None or obj.seconds is None, "steps",
          "give steps or seconds, not both")
    check(obj.steps is None or obj.steps >= 1, "steps", f"must be >= 1, got {obj.steps}")
    check(obj.seconds is None or obj.seconds > 0, "seconds",
          f"must be > 0, got {obj.seconds}")
    check(0 < obj.steady_state_fraction <= 1, "steady_state_fraction",
          f"must be in (0, 1], got {obj.steady_state_fraction}")
    check(0 <= obj.seed < 2**32, "seed", f"must be in [0, 2**32), got {obj.seed}")
    check(obj.warmup_acts >= 0, "warmup_acts", f"must be >= 0, got {obj.warmup_acts}")
    check(obj.threads >= 0, "threads", f"must be >= 0, got {obj.threads}")
    check(obj.labels is None or len(set(obj.labels)) == len(obj.labels), "labels",
          f"must be distinct, got {obj.labels}")
    resolve_device(obj.device)  # raises ConfigError naming `device`
    return obj


# ------------------------------------------------------------------------ checkpoints
@dataclass
class LoadedPolicy:
    """A trained learner rebuilt from its checkpoint, ready to act."""

    label: str
    path: Path
    run_dir: Path | None
    """The training run's directory (``<run>/checkpoints/step_*.pt``), if it is one."""
    config: Config
    """The training run's config, as stored in the checkpoint."""
    learner: Learner
    train_step: int


def config_from_checkpoint(ckpt: dict[str, Any]) -> Config:
    """The typed training config stored in a checkpoint (:func:`egac.checkpoint.load_checkpoint`).

    Raises :class:`CheckpointError` when it names an unknown algorithm or no longer fits
    this egac's schema (a checkpoint from another version).
    """
    path, tree = ckpt["path"], ckpt["config"]
    algo = tree.get("algo") if isinstance(tree.get("algo"), dict) else {}
    name = algo.get("name")
    if name not in ALGOS:
        raise CheckpointError(f"checkpoint {path}: its config names algo {name!r}; this egac "
                              f"knows {', '.join(sorted(ALGOS))}")
    if ckpt["meta"].get("algo") not in (None, name):
        raise CheckpointError(f"checkpoint {path}: meta says algo={ckpt['meta']['algo']}, its "
                              f"config algo.name={name}")
    base = OmegaConf.structured(Config)
    base.algo = copy.deepcopy(ConfigStore.instance().load(f"_schema_algo_{name}.yaml").node)
    try:
        return validate(OmegaConf.merge(base, tree))
    except (OmegaConfBaseException, ConfigError) as e:
        msg = str(e).splitlines()[0]
        raise CheckpointError(f"checkpoint {path}: its stored config does not fit this egac's "
                              f"schema ({msg}); was it written by another egac version?"
                              ) from None


def load_policy(path: str | Path, device: str | torch.device = "cpu",
                label: str | None = None) -> LoadedPolicy:
    """Load a checkpoint file (or a run directory's latest) and rebuild its learner.

    Raises :class:`CheckpointError` naming the file for a missing, unreadable or foreign
    checkpoint, or one whose learner state does not fit its own config.
    """
    ckpt = load_checkpoint(path)
    ckpt_path = Path(ckpt["path"])
    cfg = config_from_checkpoint(ckpt)
    if cfg.env.kind != "ara":
        raise CheckpointError(f"checkpoint {ckpt_path}: trained on gymnasium env "
                              f"{cfg.env.id} (env.kind={cfg.env.kind}); the tracking "
                              "experiments run the ARA's policies only (a gym run's final "
                              "evaluation is its final_eval.csv)")
    check_compatible(ckpt, {"obs_dim": OBS_DIM, "act_dim": ACT_DIM})
    device = torch.device(device)
    learner = make_learner(cfg.algo, OBS_DIM, ACT_DIM, cfg.env.action_bound, device, cfg.seed)
    try:
        learner.load_state_dict(ckpt["state"]["learner"])
    except (KeyError, ValueError, RuntimeError, TypeError) as e:
        raise CheckpointError(f"checkpoint {ckpt_path}: its learner state does not fit its "
                              f"own config (algo={cfg.algo.name}): {type(e).__name__}: "
                              f"{str(e).splitlines()[0]}") from None
    run_dir = (ckpt_path.parent.parent if ckpt_path.parent.name == CHECKPOINT_DIR else None)
    step = int(ckpt["meta"].get("global_step", 0))
    return LoadedPolicy(label or cfg.algo.name, ckpt_path, run_dir, cfg, learner, step)


def expand_checkpoints(paths: list[str]) -> list[Path]:
    """Checkpoint files for ``paths``: a file as given, a run directory's latest checkpoint,
    or, for a directory holding no checkpoint itself, the latest of every run below it
    (sorted by path). Raises :class:`CheckpointError` for a path that yields none."""
    found: list[Path] = []
    for p in paths:
        path = Path(to_absolute_path(p)) if HydraConfig.initialized() else Path(p)
        path = path.expanduser()
        if not path.exists():
            raise CheckpointError(f"checkpoint {p}: no such file or directory")
        if path.is_file():
            found.append(path)
            continue
        latest = latest_checkpoint(path)
        if latest is not None:
            found.append(latest)
            continue
        runs = sorted({c.parent.parent for c in path.rglob(f"{CHECKPOINT_DIR}/step_*.pt")})
        if not runs:
            raise CheckpointError(f"checkpoint {p}: directory holds no step_*.pt, neither "
                                  f"itself, in {CHECKPOINT_DIR}/ nor in any run below it")
        found += [latest_checkpoint(r) for r in runs]  # type: ignore[misc]
    return found


def _run_overrides(run_dir: Path | None) -> list[str]:
    f = run_dir / ".hydra" / "overrides.yaml" if run_dir else None
    if f is None or not f.exists():
        return []
    return [str(o) for o in (yaml.safe_load(f.read_text()) or [])]


def make_labels(policies: list[LoadedPolicy]) -> list[str]:
    """Distinct, file-safe names: the algorithm, plus the run's overrides that differ
    between runs of that algorithm (``ddpg-seed=1``), else the step, else an index."""
    algos = [p.config.algo.name for p in policies]
    overrides = [_run_overrides(p.run_dir) for p in policies]
    labels = []
    for i, algo in enumerate(algos):
        same = [j for j, a in enumerate(algos) if a == algo]
        label = algo
        if len(same) > 1:
            common = set.intersection(*(set(overrides[j]) for j in same))
            mine = [o for o in overrides[i] if o not in common and not re.match(r"\+?algo=", o)]
            if mine:
                label += "-" + ",".join(mine)
        labels.append(label)
    for suffix in (lambda i: f"@{policies[i].train_step}", lambda i: f"#{i}"):
        dup = [labels.count(label) > 1 for label in labels]
        labels = [label + suffix(i) if d else label
                  for i, (label, d) in enumerate(zip(labels, dup, strict=True))]
    return [re.sub(r"[^\w.,=+@#-]", "_", label) for label in labels]


# ---------------------------------------------------------------------------- rollout
def trajectory_seconds(target: TargetConfig) -> float | None:
    """The duration of one whole evaluation trajectory: three spiral turns, or one sweep of
    the planar arc there and back; ``None`` for targets without one (drift, static)."""
    radius = max(target.path_radius, 1e-9)
    if target.speed <= 0:
        return None
    if target.kind == "spiral":
        return SPIRAL_TURNS * 2 * math.pi * radius / target.speed
    if target.kind == "planar_arc":
        omega = target.speed / (radius * 0.5 * math.radians(target.arc_angle))
        return 2 * math.pi / omega
    return None


def rollout_steps(cfg: EvalConfig, control_dt: float, default: int) -> int:
    """Control steps of the rollout: ``steps``, ``seconds``, the trajectory, or ``default``."""
    if cfg.steps is not None:
        return cfg.steps
    seconds = cfg.seconds if cfg.seconds is not None else trajectory_seconds(cfg.target)
    return max(1, round(seconds / control_dt)) if seconds is not None else default


def make_tracking_env(train_cfg: Config, target: TargetConfig,
                      disturbance: DisturbanceConfig, steps: int, seed: int,
                      device: torch.device) -> ARAEnv:
    """One env with the training run's arm (``env.*`` from its config) and the evaluation
    target and disturbance, tracking for exactly ``steps`` steps without a reset."""
    env_cfg = dataclasses.replace(train_cfg.env, num_envs=1, terminate_on_success=False,
                                  max_episode_steps=steps, compile=False)
    env = ARAEnv(env_cfg, target, disturbance, device=device, seed=seed)
    env.check_finite = False
    return env


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@torch.no_grad()
def track(learner: Learner, env: ARAEnv, steps: int, global_step: int = 0,
          warmup_acts: int = 10) -> pd.DataFrame:
    """Roll the deterministic policy out for ``steps`` steps in ``env`` (``num_envs=1``).

    Returns the :data:`TRAJECTORY_COLUMNS` table, ``steps + 1`` rows (the last one has no
    action). Each ``learner.act`` and ``env.step`` call is timed separately.
    """
    if env.num_envs != 1:
        raise ValueError(f"track: expected an env with num_envs=1, got {env.num_envs}")
    device = env.device
    obs = env.reset()
    for _ in range(warmup_acts):
        learner.act(obs, global_step, explore=False)
    _sync(device)
    states, actions = [obs], []
    act_ns = np.empty(steps, dtype=np.int64)
    env_ns = np.empty(steps, dtype=np.int64)
    for k in range(steps):
        t0 = time.perf_counter_ns()
        action = learner.act(obs, global_step, explore=False)
        _sync(device)
        t1 = time.perf_counter_ns()
        out = env.step(action)
        _sync(device)
        t2 = time.perf_counter_ns()
        act_ns[k], env_ns[k] = t1 - t0, t2 - t1
        # final_obs: the state the step reached (the env resets after the last step).
        obs = out.final_obs
        states.append(obs)
        actions.append(action)
    s = torch.cat(states).double().cpu()  # (steps + 1, 9)
    a = torch.cat(actions).double().cpu().numpy() if actions else np.empty((0, 3))
    nan3 = np.full((1, 3), np.nan)
    dt = env.control_dt
    p_a, v_a, p_t = (part(s).numpy() for part in (arm_position, arm_velocity, target_position))
    v_t = (np.gradient(p_t, dt, axis=0) if len(p_t) > 1 else np.zeros_like(p_t))
    table = {
        "step": np.arange(steps + 1),
        "time": np.arange(steps + 1) * dt,
        **{f"ee_{c}": p_a[:, i] for i, c in enumerate("xyz")},
        **{f"target_{c}": p_t[:, i] for i, c in enumerate("xyz")},
        "error": np.linalg.norm(p_t - p_a, axis=1),
        **{f"ee_v{c}": v_a[:, i] for i, c in enumerate("xyz")},
        "ee_speed": np.linalg.norm(v_a, axis=1),
        **{f"target_v{c}": v_t[:, i] for i, c in enumerate("xyz")},
        **{f"action_{c}": np.concatenate((a, nan3))[:, i] for i, c in enumerate("xyz")},
        "act_time_us": np.append(act_ns / 1e3, np.nan),
        "env_step_time_us": np.append(env_ns / 1e3, np.nan),
    }
    return pd.DataFrame(table, columns=list(TRAJECTORY_COLUMNS))


def summarize(traj: pd.DataFrame, steady_state_fraction: float = 0.5,
              success_threshold: float = 0.05) -> dict[str, float]:
    """Error and timing statistics of one :func:`track` table (see the module docstring)."""
    after = traj.iloc[1:] if len(traj) > 1 else traj
    err = after["error"].to_numpy()
    t = after["time"].to_numpy()
    steady = err[len(err) - max(1, round(steady_state_fraction * len(err))):]
    outside = np.flatnonzero(err > success_threshold)
    if len(outside) == 0:
        settling = float(t[0])
    elif outside[-1] + 1 < len(err):
        settling = float(t[outside[-1] + 1])
    else:
        settling = math.nan
    act = traj["act_time_us"].dropna().to_numpy()
    env_t = traj["env_step_time_us"].dropna().to_numpy()
    return {
        "mean_error": float(err.mean()),
        "steady_state_error": float(steady.mean()),
        "steady_state_max_error": float(steady.max()),
        "max_error": float(err.max()),
        "final_error": float(err[-1]),
        "settling_time_s": settling,
        "act_time_mean_us": float(act.mean()) if len(act) else math.nan,
        "act_time_median_us": float(np.median(act)) if len(act) else math.nan,
        "act_time_p95_us": float(np.percentile(act, 95)) if len(act) else math.nan,
        "env_step_time_mean_us": float(env_t.mean()) if len(env_t) else math.nan,
    }


def _write_tensorboard(directory: Path, traj: pd.DataFrame, stats: dict[str, float],
                       train_step: int) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(directory)) as w:
        for row in traj.itertuples(index=False):
            w.add_scalar("eval/error", row.error, row.step)
            w.add_scalar("eval/ee_speed", row.ee_speed, row.step)
            if not math.isnan(row.act_time_us):
                w.add_scalar("eval/act_time_us", row.act_time_us, row.step)
        for k, v in stats.items():
            if not math.isnan(v):
                w.add_scalar(f"eval/{k}", v, train_step)


def evaluate(cfg: EvalConfig, out_dir: str | Path) -> pd.DataFrame:
    """Evaluate every checkpoint of ``cfg`` on the same trajectory; write the CSVs (module
    docstring) and return the summary table."""
    out = Path(out_dir)
    device = resolve_device(cfg.device)
    paths = expand_checkpoints(list(cfg.checkpoints))
    if cfg.labels is not None and len(cfg.labels) != len(paths):
        raise ConfigError(f"labels: {len(cfg.labels)} given for {len(paths)} "
                          f"checkpoints ({', '.join(str(p) for p in paths)})")
    # One damaged run of a sweep must not cost the others their evaluation: each checkpoint
    # that cannot be loaded is set aside with its reason and reported at the end.
    policies, labels, failures = [], [], []
    for i, path in enumerate(paths):
        try:
            policies.append(load_policy(path, device))
        except CheckpointError as e:
            failures.append((path, str(e)))
            continue
        if cfg.labels is not None:
            labels.append(cfg.labels[i])
    if not policies:
        if len(failures) == 1:
            raise CheckpointError(failures[0][1])
        raise CheckpointError(f"none of the {len(failures)} checkpoints could be evaluated: "
                              + "; ".join(reason for _, reason in failures))
    if cfg.labels is None:
        labels = make_labels(policies)
    envs = {repr(dataclasses.replace(p.config.env, num_envs=1, compile=False,
                                     max_episode_steps=1, terminate_on_success=False))
            for p in policies}
    if len(envs) > 1:
        log.warning("the checkpoints were trained on different env.* settings (arm, action "
                    "mode or control period); each tracks with its own")

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for policy, label in zip(policies, labels, strict=True):
        policy.label = label
        env_cfg = policy.config.env
        steps = rollout_steps(cfg, env_cfg.control_dt, env_cfg.max_episode_steps)
        env = make_tracking_env(policy.config, cfg.target, cfg.disturbance, steps, cfg.seed,
                                device)
        traj = track(policy.learner, env, steps, policy.train_step, cfg.warmup_acts)
        stats = summarize(traj, cfg.steady_state_fraction, env_cfg.success_threshold)
        run_out = out / label
        run_out.mkdir(parents=True, exist_ok=True)
        traj.to_csv(run_out / "trajectory.csv", index=False)
        if cfg.tensorboard:
            _write_tensorboard(run_out, traj, stats, policy.train_step)
        rows.append({
            "label": label, "algo": policy.config.algo.name, "checkpoint": str(policy.path),
            "run_dir": str(policy.run_dir) if policy.run_dir else "",
            "train_step": policy.train_step, "train_seed": policy.config.seed,
            "experiment_kind": cfg.experiment_kind, "target": cfg.target.kind,
            "disturbance": cfg.disturbance.kind, "eval_seed": cfg.seed, "steps": steps,
            "control_dt": env_cfg.control_dt, "duration_s": steps * env_cfg.control_dt,
            **stats, "device": str(device),
        })
        log.info("%s: mean error %.4f m, steady-state %.4f m, max %.4f m; act %.0f µs "
                 "(%s, step %d)", label, stats["mean_error"], stats["steady_state_error"],
                 stats["max_error"], stats["act_time_mean_us"], policy.path,
                 policy.train_step)
    summary = pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))
    summary.to_csv(out / "summary.csv", index=False)
    if failures:
        pd.DataFrame([(str(p), reason) for p, reason in failures],
                     columns=list(FAILED_COLUMNS)).to_csv(out / "failed.csv", index=False)
        raise PartialEvaluationError(summary, failures)
    return summary


# -------------------------------------------------------------------------------- CLI
@hydra.main(config_path="pkg://egac.conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    """Returns the mean steady-state error over the checkpoints, for optimising sweepers."""
    hc = HydraConfig.get()
    try:
        typed = validate_eval(cfg)
        torch.set_num_threads(resolve_threads(typed.threads))
        out = Path(to_absolute_path(typed.out_dir)) if typed.out_dir else Path(
            hc.runtime.output_dir)
        summary = evaluate(typed, out)
    except (ConfigError, CheckpointError) as e:
        if hc.mode == RunMode.MULTIRUN:
            raise
        if isinstance(e, PartialEvaluationError):
            for _, reason in e.failures:  # one line per bad run, naming its file
                log.error("not evaluated: %s", reason)
            log.error("%d of %d checkpoints evaluated, into %s; %d failed (%s)",
                      len(e.summary), len(e.summary) + len(e.failures), out / "summary.csv",
                      len(e.failures), out / "failed.csv")
        else:
            log.error("%s", e)
        sys.exit(2 if isinstance(e, ConfigError) else 1)
    log.info("wrote %s", out / "summary.csv")
    return float(summary["steady_state_error"].mean())


def cli() -> None:
    """``python -m egac.evaluate``: :func:`main`, with Hydra's errors about the command line
    as one line naming the key, exit status 2, as ``python -m egac.train`` has them."""
    from egac.train import one_line_hydra_errors

    one_line_hydra_errors(main)


if __name__ == "__main__":
    # Through the module name, not `__main__`, so launchers that pickle it can import it.
    from egac.evaluate import cli as _cli

    _cli()
