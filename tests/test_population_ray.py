"""Populations as Ray tasks (``hydra/launcher=population_ray``): real multiruns on a local
Ray cluster (egac/population/submit.py)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

from test_population_submit import GRID, command, here, runs, same_runs, sweep

from egac import analysis

__all__ = ["here"]  # the module-scoped reference sweep, a fixture

RAY = ("hydra/launcher=population_ray", "hydra.launcher.ray.init.num_cpus=2")


def test_a_ray_sweep_writes_what_the_population_sweep_writes(
        tmp_path: Path, here: analysis.SweepData) -> None:
    proc = sweep(tmp_path, "ray", *GRID, *RAY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert re.search(r"unit 1/2: jobs 0, 1 as one population: Ray task [0-9a-f]+", proc.stderr)
    assert re.search(r"unit 2/2: job 2 solo \(a population of one is a solo run\): Ray task",
                     proc.stderr)
    same_runs(analysis.load(tmp_path / "ray"), here)


def _ray_task(name: str) -> int:
    """The pid of the first process Ray has titled ``ray::<name>`` (a worker running it)."""
    for _ in range(1200):
        for p in Path("/proc").iterdir():
            try:
                if p.name.isdigit() and (p / "cmdline").read_bytes().startswith(
                        f"ray::{name}".encode()):
                    return int(p.name)
            except OSError:
                continue
        time.sleep(0.05)
    raise AssertionError(f"no Ray worker ran {name}")


def test_a_killed_ray_task_fails_its_jobs_alone(tmp_path: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    args = ("+algo=egac,ddpg", "seed=0,1", *RAY)
    proc = subprocess.Popen(command(tmp_path / "s", *args), cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    os.kill(_ray_task("population_job"), signal.SIGKILL)  # one of the two populations
    _, err = proc.communicate(timeout=300)
    assert proc.returncode != 0, err[-3000:]
    failed = re.findall(r"jobs (0, 1|2, 3): Ray task [0-9a-f]+ failed: (\w+)", err)
    assert len(failed) == 1, err[-3000:]
    assert failed[0][1] in ("WorkerCrashedError", "OutOfMemoryError", "RayTaskError")
    algo = "egac" if failed[0][0] == "0, 1" else "ddpg"
    for d in runs(tmp_path / "s"):  # the other population finished
        assert (d / "final_eval.csv").exists() != (algo in d.name), d.name
