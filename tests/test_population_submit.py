"""Populations as submitit jobs (``hydra.launcher.backend=submitit``): real multiruns through
submitit's local executor, the code path of ``hydra/launcher=population_slurm`` without a
cluster (egac/population/submit.py)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from hydra_plugins.egac_population_launcher.population_launcher import PopulationLauncher
from submitit.core.utils import FailedJobError

from egac import analysis
from egac.checks import ConfigError
from egac.population import submit

SHORT = ("+experiment=smoke", "train.total_steps=300", "env.max_episode_steps=40")
LOCAL = ("hydra/launcher=population_submitit_local",)


def command(out: Path, *args: str, steps: int = 300) -> list[str]:
    return [sys.executable, "-m", "egac.train", "-m", *args, *SHORT[:1],
            f"train.total_steps={steps}", *SHORT[2:], f"hydra.sweep.dir={out}"]


def sweep(cwd: Path, out: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    return subprocess.run(command(cwd / out, *args), cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def runs(d: Path) -> list[Path]:
    return sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith("."))


GRID = ("+algo=egac", "seed=0,1,2", "hydra.launcher.max_members=2")
"""A population of two and a solo job (a population of one)."""


@pytest.fixture(scope="module")
def here(tmp_path_factory: pytest.TempPathFactory) -> analysis.SweepData:
    """:data:`GRID` through ``hydra/launcher=population``, on this machine."""
    d = tmp_path_factory.mktemp("here")
    proc = sweep(d, "here", *GRID, "hydra/launcher=population")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return analysis.load(d / "here")


def same_runs(a: analysis.SweepData, b: analysis.SweepData) -> None:
    """The same runs, bit for bit, but for wall times and paths."""
    assert len(a.runs) == len(b.runs) == 3
    cols = [c for c in b.runs.columns if c not in ("training_time_s", "path")]
    pd.testing.assert_frame_equal(a.runs[cols].sort_values("run", ignore_index=True),
                                  b.runs[cols].sort_values("run", ignore_index=True))
    keys = ["run", "episode", "step", "return", "length", "success"]
    pd.testing.assert_frame_equal(a.episodes[keys].sort_values(keys[:2], ignore_index=True),
                                  b.episodes[keys].sort_values(keys[:2], ignore_index=True))


def test_a_submitit_sweep_writes_what_the_population_sweep_writes(
        tmp_path: Path, here: analysis.SweepData) -> None:
    sub = sweep(tmp_path, "sub", *GRID, *LOCAL)
    assert sub.returncode == 0, sub.stderr[-3000:]
    err = sub.stderr
    # A population of two and a solo job (a population of one), each its own submitit job.
    assert re.search(r"unit 1/2: jobs 0, 1 as one population: submitit local job \d+", err)
    assert re.search(r"unit 2/2: job 2 solo \(a population of one is a solo run\): "
                     r"submitit local job \d+", err)
    logs = sorted((tmp_path / "sub" / ".submitit").glob("*/*_log.err"))
    assert len(logs) == 2
    assert any("population of 2 members done" in p.read_text() for p in logs)
    assert not (tmp_path / "sub" / ".submitit" / "%j").exists()
    same_runs(analysis.load(tmp_path / "sub"), here)
    for d in runs(tmp_path / "sub"):
        assert (d / "checkpoints" / "step_000000300.pt").exists()
        assert (d / ".hydra" / "overrides.yaml").exists()
    # The population's job started again from its own submission, as SLURM requeues a job
    # (its pickle unchanged, members not marked for resuming): it resumes them from their
    # checkpoints (at the end already: nothing trained, nothing rewritten).
    pop = next(p for p in logs if "population of 2 members done" in p.read_text())
    pickle = next(pop.parent.glob("*_submitted.pkl"))
    before = {d: (d / "episodes.csv").read_bytes() for d in runs(tmp_path / "sub")}
    again = subprocess.run(
        [sys.executable, "-c", "import sys\n"
         "from submitit.core.utils import DelayedSubmission\n"
         "rets = DelayedSubmission.load(sys.argv[1]).result()\n"
         "print('statuses', *[r.status.name for r in rets])", str(pickle)],
        env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True,
        timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "statuses COMPLETED COMPLETED" in again.stdout
    assert before == {d: (d / "episodes.csv").read_bytes() for d in runs(tmp_path / "sub")}


def _children(pid: int) -> list[int]:
    for _ in range(400):
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        if kids:
            return [int(k) for k in kids]
        time.sleep(0.05)
    raise AssertionError(f"submitit's controller {pid} started no task")


def test_a_killed_submitit_job_fails_its_jobs_alone_and_a_rerun_trains_them(
        tmp_path: Path) -> None:
    args = ("+algo=egac,ddpg", "seed=0,1", *LOCAL)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.Popen(command(tmp_path / "s", *args), cwd=tmp_path, env=env,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    seen = []
    for line in proc.stderr:  # the Eg-ac population's job: kill its task as OOM would
        seen.append(line)
        m = re.search(r"unit 1/2: jobs 0, 1 as one population: submitit local job (\d+)", line)
        if m:
            killed = m.group(1)
            for pid in _children(int(killed)):
                os.kill(pid, signal.SIGKILL)
            break
    err = "".join(seen) + proc.stderr.read()
    assert proc.wait(timeout=300) != 0, err[-3000:]
    assert (f"jobs 0, 1: submitit job {killed} failed: its process ended without a result"
            in err), err[-3000:]
    done = [d for d in runs(tmp_path / "s") if "ddpg" in d.name]
    assert len(done) == 2
    for d in done:
        assert (d / "checkpoints" / "step_000000300.pt").exists()
    for d in runs(tmp_path / "s"):
        if "egac" in d.name:
            assert not (d / "final_eval.csv").exists()
    # The same sweep again: the DDPG members are read from their last checkpoints, the
    # Eg-ac ones train.
    again = subprocess.run(command(tmp_path / "s", *args), cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert re.search(r"unit 1/2: jobs 0, 1 as one population: submitit local job", again.stderr)
    res = analysis.load(tmp_path / "s").runs
    assert sorted(res["algo"]) == ["ddpg", "ddpg", "egac", "egac"]
    for d in runs(tmp_path / "s"):
        assert (d / "final_eval.csv").exists()


def test_the_launcher_refuses_a_submitit_block_that_cannot_work(tmp_path: Path) -> None:
    local = {"cluster": "local", "folder": str(tmp_path / "%j"), "cpus_per_task": 1}
    PopulationLauncher(backend="submitit", submitit=local)  # fine
    with pytest.raises(ValueError, match=r"hydra.launcher.backend: must be processes, "
                                         r"submitit or ray, got 'slurm'"):
        PopulationLauncher(backend="slurm")
    with pytest.raises(ConfigError, match=r"hydra.launcher.ray.remote.max_retries: must be 0, "
                                          r"got 3: .* re-run the sweep"):
        PopulationLauncher(backend="ray", ray={"remote": {"max_retries": 3}})
    with pytest.raises(ConfigError, match=r"hydra.launcher.ray.inti: unknown"):
        PopulationLauncher(backend="ray", ray={"inti": {}})
    with pytest.raises(ValueError, match=r"hydra.launcher.processes: 2 workers .* backend=ray"):
        PopulationLauncher(backend="ray", processes=2)
    with pytest.raises(ConfigError, match=r"hydra.launcher.submitit.cluster: must be one of "
                                          r"local, slurm, debug, got 'pbs'"):
        PopulationLauncher(backend="submitit", submitit={**local, "cluster": "pbs"})
    with pytest.raises(ConfigError, match=r"hydra.launcher.submitit: .*'cpus_per_tsk'"):
        PopulationLauncher(backend="submitit", submitit={**local, "cpus_per_tsk": 2})
    with pytest.raises(ValueError, match=r"hydra.launcher.processes: 2 workers .* leave "
                                         r"processes at 1"):
        PopulationLauncher(backend="submitit", submitit=local, processes=2)
    with pytest.raises(ConfigError, match=r"hydra.launcher.submitit.nodes: must be 1, got 2"):
        PopulationLauncher(backend="submitit", submitit={**local, "nodes": 2})
    with pytest.raises(ConfigError, match=r"hydra.launcher.ray.init.num_cpus: must be null "
                                          r"with init.address \(auto\)"):
        PopulationLauncher(backend="ray", ray={"init": {"address": "auto", "num_cpus": 2}})
    with pytest.raises(ConfigError, match=r"hydra.launcher.submitit.folder"):
        PopulationLauncher(backend="submitit", submitit={"cluster": "local"})
    if not any(Path(p, "srun").exists() for p in os.environ.get("PATH", "").split(":")):
        with pytest.raises(ConfigError, match=r"cluster: slurm: .*population_submitit_local"):
            PopulationLauncher(backend="submitit", submitit={**local, "cluster": "slurm"})
    assert not list(tmp_path.iterdir())  # checking made no folder


def test_population_slurm_composes_and_is_refused_where_there_is_no_slurm(
        tmp_path: Path) -> None:
    shown = subprocess.run([sys.executable, "-m", "egac.train", "--cfg", "hydra", "--resolve",
                            "--package", "hydra.launcher", "+algo=egac",
                            "hydra/launcher=population_slurm",
                            "hydra.launcher.submitit.slurm_partition=gpu",
                            f"hydra.sweep.dir={tmp_path / 's'}"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert shown.returncode == 0, shown.stderr[-3000:]
    for line in ("backend: submitit", "cluster: slurm", "slurm_partition: gpu",
                 f"folder: {tmp_path / 's'}/.submitit/%j", "max_members: 64"):
        assert line in shown.stdout, shown.stdout
    if any(Path(p, "srun").exists() for p in os.environ.get("PATH", "").split(":")):
        return  # a SLURM cluster: submitting is not this test's business
    proc = sweep(tmp_path, "s", "+algo=egac", "seed=0,1", "hydra/launcher=population_slurm")
    assert proc.returncode != 0
    assert ("hydra.launcher.submitit.cluster: slurm: Could not detect \"srun\"" in proc.stderr
            and "population_submitit_local runs the same jobs here" in proc.stderr), proc.stderr
    assert not (tmp_path / "s").exists()  # refused before the sweep dir was made



def test_a_failed_job_is_reported_by_its_exception(tmp_path: Path) -> None:
    """A job that raised (submitit's FailedJobError, a kind of UncompletedJobError) reads as
    its exception, not as a job that died (the other kind: the kill test above)."""
    ex = submit.executor({"cluster": "local", "folder": str(tmp_path / "%j"),
                          "timeout_min": 5})
    job = ex.submit(int, "not a number")
    with pytest.raises(FailedJobError) as e:
        job.result()
    assert (submit.why_failed(e.value)
            == "ValueError: invalid literal for int() with base 10: 'not a number'")


@pytest.mark.parametrize(("backend", "module", "extra"),
                         [("submitit", "submitit", "launchers"), ("ray", "ray", "ray")])
def test_a_backend_without_its_package_says_what_to_install(
        monkeypatch: pytest.MonkeyPatch, backend: str, module: str, extra: str) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # what `import` meets where it is absent
    with pytest.raises(ConfigError, match=rf"hydra.launcher.backend: {backend} needs the "
                                          rf"{module} package, .*pip install -e '\.\[{extra}\]'"):
        PopulationLauncher(backend=backend)
