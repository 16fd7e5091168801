"""``benchmarks/soak.py``: the kill -9 + resume= soak, run short."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from conftest import load_benchmark


def test_kill_resume_soak_ends_bit_identical(tmp_path: Path) -> None:
    soak = load_benchmark("soak")
    record = soak.main(["kill-resume", "--kills", "2", "--steps", "400", "--seed", "1",
                        "--json", str(tmp_path / "soak.json")])
    assert record["kills"] == 2 and len(record["kill_log"]) == 2
    assert record["identical"], record["differences"]
    assert (tmp_path / "soak.json").exists()


def test_the_soak_comparison_sees_a_changed_run(tmp_path: Path) -> None:
    """The identity check is not vacuous: one flipped episode row or weight is found."""
    soak = load_benchmark("soak")
    settings = [*soak.KILL_RESUME_SETTINGS, "train.total_steps=200", "+algo=ddpg"]
    runs = {}
    for seed in (0, 1):
        runs[seed] = tmp_path / f"s{seed}"
        subprocess.run([sys.executable, "-m", "egac.train", *settings, f"seed={seed}",
                        f"hydra.run.dir={runs[seed]}"], check=True, capture_output=True)
    same = tmp_path / "same"
    shutil.copytree(runs[0], same)
    assert soak.compare_runs(runs[0], same) == []
    diffs = soak.compare_runs(runs[0], runs[1])
    assert "episodes.csv" in diffs and any("learner.actor" in d for d in diffs)
