"""Real Hydra multiruns through the launcher plugins, with tiny budgets (+experiment=smoke)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2


def sweep(tmp_path: Path, *args: str, timeout: int = 400) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0",
           "RAY_USAGE_STATS_ENABLED": "0"}
    return subprocess.run(
        # +experiment after +algo: Hydra composes appended groups in command-line order, so
        # the preset's algo.* values then override the algo's defaults.
        [sys.executable, "-m", "egac.train", "-m", *args, "+experiment=smoke",
         "hydra.sweep.dir=sweep"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout)


def hparams(run_dir: Path) -> dict[str, float | str]:
    ea = EventAccumulator(str(run_dir))
    ea.Reload()
    content = ea.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    info = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    return {k: (v.number_value if v.HasField("number_value") else v.string_value)
            for k, v in info.hparams.items()}


def run_dirs(tmp_path: Path) -> dict[str, Path]:
    """The sweep's job directories (launchers add their own, e.g. ``.submitit``)."""
    return {p.name: p for p in (tmp_path / "sweep").iterdir() if (p / ".hydra").is_dir()}


GRID = ("+algo=egac", "algo.arc.eta_cap=0.1,0.3", "algo.arc.cutoff_step=50,150")


def assert_2x2_grid(tmp_path: Path, proc: subprocess.CompletedProcess[str]) -> None:
    """Four run dirs with event files whose HPARAMS are the four (η cap, cutoff) pairs."""
    assert proc.returncode == 0, proc.stderr[-3000:]
    dirs = run_dirs(tmp_path)
    assert len(dirs) == 4
    seen = set()
    for name, run in dirs.items():
        assert list(run.glob("events.out.tfevents.*")), name
        assert (run / "episodes.csv").exists()
        hp = hparams(run)
        seen.add((hp["algo.arc.eta_cap"], hp["algo.arc.cutoff_step"]))
        # The directory is named from the overrides, so TensorBoard's run names read them.
        assert f"algo.arc.eta_cap={hp['algo.arc.eta_cap']:g}" in name
        assert f"algo.arc.cutoff_step={int(hp['algo.arc.cutoff_step'])}" in name
    assert seen == {(0.1, 50), (0.1, 150), (0.3, 50), (0.3, 150)}


def test_joblib_2x2_sweep_over_eta_cap_and_cutoff(tmp_path: Path) -> None:
    assert_2x2_grid(tmp_path, sweep(tmp_path, *GRID, "hydra/launcher=local",
                                    "hydra.launcher.n_jobs=2"))


def test_submitit_local_2x2_sweep(tmp_path: Path) -> None:
    assert_2x2_grid(tmp_path, sweep(tmp_path, *GRID, "hydra/launcher=submitit_local_cpu"))


def test_ray_local_cluster_2x2_sweep(tmp_path: Path) -> None:
    assert_2x2_grid(tmp_path, sweep(tmp_path, *GRID, "hydra/launcher=ray_local",
                                    "hydra.launcher.ray.init.num_cpus=2"))


def test_a_crashing_job_is_reported_and_the_others_keep_their_results(tmp_path: Path) -> None:
    # eta_cap=2.0 is out of range: that job fails at validation, the other one trains.
    proc = sweep(tmp_path, "+algo=egac", "algo.arc.eta_cap=0.3,2.0", "hydra/launcher=local",
                 "hydra.launcher.n_jobs=2")
    # The failed job's refusal ends the sweep as a solo run's does: its one line and
    # exit status 2, after Hydra's line naming the job's overrides, no traceback.
    assert proc.returncode == 2
    assert "algo.arc.eta_cap: must be in [0, 1], got 2.0" in proc.stderr
    assert "Error executing job with overrides: ['+algo=egac', 'algo.arc.eta_cap=2.0'" in (
        proc.stderr) and "Traceback" not in proc.stderr
    dirs = run_dirs(tmp_path)
    good = next(r for n, r in dirs.items() if "eta_cap=0.3" in n)
    assert hparams(good)["algo.arc.eta_cap"] == pytest.approx(0.3)
    assert (good / "checkpoints" / "step_000000200.pt").exists()
    assert (good / "episodes.csv").exists()
