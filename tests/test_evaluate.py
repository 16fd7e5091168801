"""``python -m egac.evaluate``: tracking rollouts of trained checkpoints (Exp. 1 and 2)."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from omegaconf import OmegaConf
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from egac.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint, save_checkpoint
from egac.compose import compose
from egac.config import ConfigError
from egac.evaluate import (
    SUMMARY_COLUMNS,
    TRAJECTORY_COLUMNS,
    EvalConfig,
    evaluate,
    load_policy,
    make_labels,
    make_tracking_env,
    rollout_steps,
    track,
    trajectory_seconds,
    validate_eval,
)
from egac.sim.config import DisturbanceConfig, TargetConfig
from egac.sim.targets import Target

TIMING = ["act_time_us", "env_step_time_us"]


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}


def _cli(module: str, *args: str, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=cwd, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _done(p: subprocess.Popen[str]) -> subprocess.CompletedProcess[str]:
    out, err = p.communicate(timeout=300)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Tiny trained checkpoints of the three learners, two seeds each."""
    root = tmp_path_factory.mktemp("train")
    proc = _done(_cli("egac.train", "-m", "+algo=ddpg,sac,egac", "seed=0,1",
                      "+experiment=smoke", "train.total_steps=120", "device=cpu",
                      "hydra.sweep.dir=sweep", cwd=root))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root / "sweep"


def _run(sweep: Path, algo: str, seed: int = 0) -> Path:
    return next(p for p in sweep.iterdir() if f"+algo={algo}," in p.name and f"seed={seed}"
                in p.name)


def _cfg(*overrides: str):  # type: ignore[no-untyped-def]
    return validate_eval(compose(overrides, "evaluate"))


# ------------------------------------------------------------------------- the CLI
@pytest.fixture(scope="module")
def exp1(sweep: Path) -> Path:
    out = sweep.parent / "exp1"
    proc = _done(_cli("egac.evaluate", f"checkpoints={sweep}", "steps=30",
                      f"hydra.run.dir={out}", cwd=sweep.parent))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_evaluate_tracks_every_run_of_a_sweep_on_one_trajectory(exp1: Path) -> None:
    summary = pd.read_csv(exp1 / "summary.csv")
    assert list(summary.columns) == list(SUMMARY_COLUMNS)
    assert sorted(summary["label"]) == ["ddpg-seed=0", "ddpg-seed=1", "egac-seed=0",
                                        "egac-seed=1", "sac-seed=0", "sac-seed=1"]
    assert set(summary["experiment_kind"]) == {"exp1"}
    assert set(summary["target"]) == {"spiral"} and set(summary["disturbance"]) == {"base_sway"}
    assert set(summary["steps"]) == {30} and set(summary["train_step"]) == {120}
    tracks = {r.label: pd.read_csv(exp1 / r.label / "trajectory.csv")
              for r in summary.itertuples()}
    first = tracks["ddpg-seed=0"]
    target = ["time", "target_x", "target_y", "target_z", "target_vx", "target_vy",
              "target_vz"]
    for label, t in tracks.items():
        assert list(t.columns) == list(TRAJECTORY_COLUMNS)
        assert len(t) == 31 and t["step"].tolist() == list(range(31))
        # Same seed: every policy starts from the same arm pose and tracks the same target.
        pd.testing.assert_frame_equal(t[target], first[target], obj=label)
        assert t.loc[0, ["ee_x", "ee_y", "ee_z"]].tolist() == first.loc[
            0, ["ee_x", "ee_y", "ee_z"]].tolist()
        np.testing.assert_allclose(
            t["error"], np.linalg.norm(t[["target_x", "target_y", "target_z"]].to_numpy()
                                       - t[["ee_x", "ee_y", "ee_z"]].to_numpy(), axis=1),
            rtol=1e-6)
        assert (t[TIMING].iloc[:-1] > 0).all().all() and t[TIMING].iloc[-1].isna().all()
        row = summary.set_index("label").loc[label]
        assert row["mean_error"] == pytest.approx(t["error"].iloc[1:].mean())
        assert row["steady_state_error"] == pytest.approx(t["error"].iloc[16:].mean())
        assert row["max_error"] == pytest.approx(t["error"].iloc[1:].max())
        assert row["act_time_mean_us"] == pytest.approx(t["act_time_us"].mean())
    # The spiral really is spatial and the sway really moves it in the body frame.
    assert first["target_z"].std() > 0
    assert first["target_vx"].abs().max() > 0.03  # faster than the 0.03 m/s path alone


def test_evaluate_writes_eval_scalars_for_tensorboard(exp1: Path) -> None:
    ea = EventAccumulator(str(exp1 / "egac-seed=0"))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    assert {"eval/error", "eval/ee_speed", "eval/act_time_us", "eval/mean_error",
            "eval/steady_state_error", "eval/max_error"} <= tags
    assert len(ea.Scalars("eval/error")) == 31


@pytest.fixture(scope="module")
def cli_errors(sweep: Path) -> dict[str, subprocess.CompletedProcess[str]]:
    calls = {
        "missing": ("checkpoints=does/not/exist", "hydra.run.dir=o1"),
        "kind": (f"checkpoints={sweep}", "experiment_kind=exp3", "hydra.run.dir=o2"),
        "help": ("--help",),
    }
    procs = {k: _cli("egac.evaluate", *a, cwd=sweep.parent) for k, a in calls.items()}
    return {k: _done(p) for k, p in procs.items()}


@pytest.mark.parametrize(("case", "rc", "message"), [
    ("missing", 1, "checkpoint does/not/exist: no such file or directory"),
    ("kind", 2, "experiment_kind: must be one of exp1, exp2, got 'exp3'"),
])
def test_the_cli_stops_with_a_one_line_message(cli_errors, case: str, rc: int,
                                               message: str) -> None:
    proc = cli_errors[case]
    assert proc.returncode == rc, proc.stderr[-2000:]
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_corrupt_run_of_a_sweep_is_reported_and_the_others_evaluated(sweep: Path,
                                                                      tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "sweep"
    shutil.copytree(sweep, copy)
    bad = latest_checkpoint(_run(copy, "sac", seed=1))
    bad.write_bytes(bad.read_bytes()[:1000])
    proc = _done(_cli("egac.evaluate", f"checkpoints={copy}", "steps=5",
                      f"hydra.run.dir={tmp_path / 'out'}", cwd=tmp_path))
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert f"not evaluated: checkpoint {bad}: file is truncated" in proc.stderr
    assert "5 of 6 checkpoints evaluated" in proc.stderr
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert sorted(summary["label"]) == ["ddpg-seed=0", "ddpg-seed=1", "egac-seed=0",
                                        "egac-seed=1", "sac"]
    failed = pd.read_csv(tmp_path / "out" / "failed.csv")
    assert failed["checkpoint"].tolist() == [str(bad)]
    assert failed["reason"].str.contains("file is truncated").all()


def test_help_describes_the_evaluation(cli_errors) -> None:  # type: ignore[no-untyped-def]
    proc = cli_errors["help"]
    assert proc.returncode == 0, proc.stderr
    assert "egac.evaluate" in proc.stdout and "experiment_kind: exp1" in proc.stdout


# ------------------------------------------------------------------------- the API
def test_exp2_is_the_planar_arc_on_a_still_base(sweep: Path,
                                                tmp_path: Path) -> None:
    # A run directory's name holds '=' and ',': Hydra's grammar wants it quoted.
    cfg = _cfg(f"checkpoints='{_run(sweep, 'ddpg')}'", "experiment_kind=exp2", "steps=20",
               "tensorboard=false")
    assert (cfg.target.kind, cfg.disturbance.kind) == ("planar_arc", "none")
    summary = evaluate(cfg, tmp_path)
    assert summary["label"].tolist() == ["ddpg"]
    t = pd.read_csv(tmp_path / "ddpg" / "trajectory.csv")
    assert t["target_z"].nunique() == 1  # planar, and no sway
    assert not list((tmp_path / "ddpg").glob("events.out.tfevents.*"))  # tensorboard=false
    # An explicit part overrides the preset.
    assert _cfg("checkpoints=x", "experiment_kind=exp2", "target.kind=static").target.kind == (
        "static")


def test_default_duration_is_the_whole_trajectory() -> None:
    spiral = _cfg("checkpoints=x").target
    assert trajectory_seconds(spiral) == pytest.approx(3 * 2 * math.pi * 0.06 / 0.03)
    assert rollout_steps(_cfg("checkpoints=x"), 0.05, 256) == 754
    assert rollout_steps(_cfg("checkpoints=x", "seconds=2.01"), 0.05, 256) == 40
    assert rollout_steps(_cfg("checkpoints=x", "steps=7"), 0.05, 256) == 7
    assert rollout_steps(_cfg("checkpoints=x", "target.kind=static"), 0.05, 256) == 256
    arc = _cfg("checkpoints=x", "experiment_kind=exp2").target
    period = trajectory_seconds(arc)
    path = Target(arc)
    params = torch.tensor([arc.center])
    at = [path.position(params, torch.tensor([s])) for s in (0.0, period / 4, period)]
    torch.testing.assert_close(at[2], at[0], atol=1e-6, rtol=0)  # back where it started
    assert float((at[1] - at[0]).norm()) > 0.05  # after sweeping out to one end


def test_composed_defaults_are_the_eval_config_defaults() -> None:
    """The evaluation YAML restates no default: exp1's target and disturbance aside, the
    composed config is ``EvalConfig``'s."""
    composed = OmegaConf.to_container(compose(["checkpoints=x"], "evaluate"), resolve=True)
    expected = EvalConfig(checkpoints="x", target=TargetConfig(kind="spiral"),
                          disturbance=DisturbanceConfig(kind="base_sway"))
    assert composed == OmegaConf.to_container(OmegaConf.structured(expected))


def test_the_same_seed_gives_the_same_rollout(sweep: Path) -> None:
    policy = load_policy(_run(sweep, "egac"))
    runs = []
    for _ in range(2):
        env = make_tracking_env(policy.config, TargetConfig(kind="spiral"),
                                policy.config.disturbance, 25, seed=4, device=torch.device(
                                    "cpu"))
        runs.append(track(policy.learner, env, 25, policy.train_step).drop(columns=TIMING))
    pd.testing.assert_frame_equal(runs[0], runs[1])


def test_the_learner_is_rebuilt_from_the_checkpoints_own_config(sweep: Path) -> None:
    policy = load_policy(_run(sweep, "egac"))
    # The smoke experiment's tiny networks: nothing in the evaluation config says so.
    assert policy.config.algo.actor_hidden == [16, 16, 16]
    assert policy.config.algo.name == "egac" and policy.train_step == 120
    assert policy.path == latest_checkpoint(_run(sweep, "egac"))
    # Evaluation acts with Eg-ac's actor alone: no exploration noise, no encourager blend.
    obs = torch.tensor([[0.1, 0.0, 0.05, 0.0, 0.0, 0.0, 0.2, 0.05, 0.0]])
    actor = policy.learner.ddpg.actor.eval()
    with torch.no_grad():
        torch.testing.assert_close(policy.learner.act(obs, policy.train_step, explore=False),
                                   actor(obs))


def test_labels_tell_apart_runs_and_checkpoints_of_one_algorithm(sweep: Path) -> None:
    ddpg0, sac = load_policy(_run(sweep, "ddpg")), load_policy(_run(sweep, "sac"))
    ddpg1 = load_policy(_run(sweep, "ddpg", seed=1))
    assert make_labels([ddpg0, sac]) == ["ddpg", "sac"]
    assert make_labels([ddpg0, ddpg1, sac]) == ["ddpg-seed=0", "ddpg-seed=1", "sac"]
    assert make_labels([ddpg0, ddpg0]) == ["ddpg@120#0", "ddpg@120#1"]


def _altered(sweep: Path, tmp_path: Path, edit) -> Path:  # type: ignore[no-untyped-def]
    ckpt = load_checkpoint(_run(sweep, "ddpg"))
    edit(ckpt)
    return save_checkpoint(tmp_path / "step_000000120.pt", ckpt["meta"], ckpt["config"],
                           ckpt["state"])


def test_a_checkpoint_from_another_schema_is_refused_by_name(sweep: Path,
                                                             tmp_path: Path) -> None:
    path = _altered(sweep, tmp_path, lambda c: c["config"]["algo"].update(new_knob=1))
    with pytest.raises(CheckpointError, match=r"step_000000120.pt: its stored config does not "
                                              r"fit this egac's schema.*new_knob"):
        load_policy(path)
    path = _altered(sweep, tmp_path, lambda c: c["config"]["algo"].update(name="ppo"))
    with pytest.raises(CheckpointError, match="its config names algo 'ppo'"):
        load_policy(path)


def test_a_learner_state_that_does_not_fit_its_config_is_refused(sweep: Path,
                                                                 tmp_path: Path) -> None:
    path = _altered(sweep, tmp_path,
                    lambda c: c["config"]["algo"].update(actor_hidden=[32, 32, 32]))
    with pytest.raises(CheckpointError, match="its learner state does not fit its own config"):
        load_policy(path)


def test_unusable_checkpoint_paths_are_named(sweep: Path,
                                             tmp_path: Path) -> None:
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
    (tmp_path / "empty").mkdir()
    cases = {"does/not/exist": "checkpoint does/not/exist: no such file or directory",
             str(tmp_path / "garbage.pt"): "file is truncated or not a torch checkpoint",
             str(tmp_path / "empty"): "directory holds no step_*.pt"}
    for path, message in cases.items():
        with pytest.raises(CheckpointError, match=re.escape(message)):
            evaluate(_cfg(f"checkpoints='{path}'", "steps=2"), tmp_path / "out")
    with pytest.raises(ConfigError, match="checkpoints: missing; give checkpoint files"):
        _cfg()
    assert not (tmp_path / "out").exists()


def test_settings_are_checked_before_anything_runs(sweep: Path,
                                                   tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="steps: give steps or seconds, not both"):
        _cfg("checkpoints=x", "steps=3", "seconds=1")
    with pytest.raises(ConfigError, match="steady_state_fraction: must be in"):
        _cfg("checkpoints=x", "steady_state_fraction=0")
    with pytest.raises(ConfigError, match="labels: 1 given for 6 checkpoints"):
        evaluate(_cfg(f"checkpoints={sweep}", "labels=[a]", "steps=2"), tmp_path)
    assert not any(tmp_path.iterdir())
