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


def _descendants(root: int) -> set[int]:
    parents: dict[int, int] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:  # stat: "pid (comm) state ppid ..."; comm may hold spaces
                parents[int(p.name)] = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    out, todo = set(), [root]
    while todo:
        parent = todo.pop()
        kids = [c for c, par in parents.items() if par == parent and c not in out]
        out.update(kids)
        todo.extend(kids)
    return out


def _ray_task(root: int, name: str) -> int:
    """The pid of a process under ``root`` that Ray has titled ``ray::<name>`` (a worker of
    the cluster the sweep started, running that task)."""
    for _ in range(1200):
        for pid in _descendants(root):
            try:
                if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(f"ray::{name}".encode()):
                    return pid
            except OSError:
                continue
        time.sleep(0.05)
    raise AssertionError(f"no Ray worker under {root} ran {name}")


def test_a_killed_ray_task_fails_its_jobs_alone_and_a_rerun_trains_them(
        tmp_path: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    args = ("+algo=egac,ddpg", "seed=0,1", *RAY)
    # 600 steps: the populations train long after the kill below lands.
    proc = subprocess.Popen(command(tmp_path / "s", *args, steps=600), cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    os.kill(_ray_task(proc.pid, "population_job"), signal.SIGKILL)  # one of the two
    _, err = proc.communicate(timeout=300)
    assert proc.returncode != 0, err[-3000:]
    failed = re.findall(r"jobs (0, 1|2, 3): Ray task [0-9a-f]+ failed: (\w+)", err)
    assert len(failed) == 1, err[-3000:]
    assert failed[0][1] in ("WorkerCrashedError", "OutOfMemoryError", "RayTaskError")
    algo = "egac" if failed[0][0] == "0, 1" else "ddpg"
    for d in runs(tmp_path / "s"):  # the other population finished
        assert (d / "final_eval.csv").exists() != (algo in d.name), d.name
    again = subprocess.run(command(tmp_path / "s", *args, steps=600), cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    for d in runs(tmp_path / "s"):
        assert (d / "checkpoints" / "step_000000600.pt").exists(), d.name
