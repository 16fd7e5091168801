"""``hydra/launcher=population``: real Hydra multiruns trained as populations (tiny budgets)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

from egac import analysis
from egac.compose import compose
from egac.config import validate
from egac.population.sweep import Job, fill, member_bytes, plan

SHORT = ("+experiment=smoke", "train.total_steps=300", "env.max_episode_steps=40")


def sweep(cwd: Path, out: str, *args: str, timeout: int = 300) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    # +experiment=smoke (in SHORT) after the test's +algo: groups compose in command order.
    return subprocess.run([sys.executable, "-m", "egac.train", "-m", *args, *SHORT,
                           f"hydra.sweep.dir={out}"],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_population_sweep_reads_like_the_joblib_sweep_of_the_same_grid(tmp_path: Path) -> None:
    grid = ("+algo=egac", "algo.arc.eta_cap=0.1,0.3", "seed=0,1")
    pop = sweep(tmp_path, "pop", *grid, "hydra/launcher=population")
    assert pop.returncode == 0, pop.stderr[-3000:]
    assert "jobs 0, 1, 2, 3 as one population" in pop.stderr
    solo = sweep(tmp_path, "solo", *grid, "hydra/launcher=local", "hydra.launcher.n_jobs=2")
    assert solo.returncode == 0, solo.stderr[-3000:]
    a, b = analysis.load(tmp_path / "pop"), analysis.load(tmp_path / "solo")
    keys = ["run", "algo", "overrides", "seed"]
    assert sorted(a.runs["run"]) == sorted(b.runs["run"])
    assert len(a.runs) == 4
    cols = [c for c in b.runs.columns if c not in ("training_time_s", "path")]
    pd.testing.assert_frame_equal(a.runs[cols].sort_values("run", ignore_index=True),
                                  b.runs[cols].sort_values("run", ignore_index=True))
    # The same tags at the same steps in every run (wall-clock tags aside).
    assert set(map(tuple, a.scalars[[*keys, "step", "tag"]].values)) == set(
        map(tuple, b.scalars[[*keys, "step", "tag"]].values))
    # Members train as their solo runs do: the same episodes, returns to rounding.
    ea = a.episodes.sort_values([*keys, "episode"], ignore_index=True)
    eb = b.episodes.sort_values([*keys, "episode"], ignore_index=True)
    assert len(ea) > 8
    pd.testing.assert_frame_equal(ea[[*keys, "step", "episode", "length", "success"]],
                                  eb[[*keys, "step", "episode", "length", "success"]])
    np.testing.assert_allclose(ea["return"], eb["return"], rtol=1e-4, atol=1e-4)
    for run in a.runs["run"]:
        d = tmp_path / "pop" / run
        assert (d / "checkpoints" / "step_000000300.pt").exists()
        assert (d / "train.log").read_text().count("population of 4 members") >= 1
        assert (OmegaConf.load(d / ".hydra" / "overrides.yaml")
                == OmegaConf.load(tmp_path / "solo" / run / ".hydra" / "overrides.yaml"))


def test_a_mixed_sweep_splits_into_one_population_per_algo_side_by_side(
        tmp_path: Path) -> None:
    proc = sweep(tmp_path, "mixed", "+algo=ddpg,egac,sac", "seed=0,1",
                 "hydra/launcher=population", "hydra.launcher.processes=2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    err = proc.stderr
    assert "6 jobs in 3 units" in err
    assert "3 populations side by side in 2 worker processes, 1 torch thread each" in err
    assert "jobs 0, 1 as one population (in a worker)" in err  # ddpg, seeds 0 and 1
    assert "jobs 2, 3 as one population (in a worker)" in err  # egac
    assert "jobs 4, 5 as one population (in a worker)" in err  # sac
    runs = analysis.load(tmp_path / "mixed").runs
    assert sorted(runs["algo"]) == ["ddpg", "ddpg", "egac", "egac", "sac", "sac"]
    for d in (tmp_path / "mixed").iterdir():
        if d.is_dir() and not d.name.startswith("."):
            assert (d / "checkpoints" / "step_000000300.pt").exists()
            assert "population of 2 members" in (d / "train.log").read_text()


def test_a_job_that_cannot_start_fails_alone(tmp_path: Path) -> None:
    proc = sweep(tmp_path, "bad", "+algo=egac", "algo.arc.eta_cap=0.3,2.0", "seed=0,1",
                 "hydra/launcher=population")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr  # as a solo refusal
    assert "algo.arc.eta_cap: must be in [0, 1], got 2.0" in proc.stderr
    good = [p for p in (tmp_path / "bad").iterdir() if "eta_cap=0.3" in p.name]
    assert len(good) == 2
    for d in good:
        assert (d / "checkpoints" / "step_000000300.pt").exists()
    assert "jobs 0, 1 as one population" in proc.stderr


def _job(idx: int, *overrides: str, algo: str = "egac") -> Job:
    cfg = compose([f"+algo={algo}", *overrides])
    return Job(idx, list(overrides), cfg, cfg, Path(f"run{idx}"), typed=validate(cfg))


def test_plan_groups_by_everything_but_member_keys_and_splits_by_budget() -> None:
    jobs = [_job(0, "seed=0"), _job(1, "seed=1", "algo.arc.eta_cap=0.1"),
            _job(2, "algo.batch_size=64"), _job(3, "seed=3"), _job(4, "algo.dropout=0.5")]
    units = plan(jobs, max_members=64, memory_budget_gb=None)
    assert [[j.idx for j in u.jobs] for u in units] == [[0, 1, 3], [2], [4]]
    assert [u.solo_reason for u in units[:2]] == [None, "a population of one is a solo run"]
    assert units[2].solo_reason is not None and "dropout" in units[2].solo_reason
    per = member_bytes(jobs[0].typed)
    assert 10e6 < per < 30e6  # 100 000 buffer rows of 89 B, and the networks
    units = plan(jobs[:2] + jobs[3:4], max_members=64, memory_budget_gb=2.5 * per / 2**30)
    assert [[j.idx for j in u.jobs] for u in units] == [[0, 1], [3]]
    units = plan(jobs[:2] + jobs[3:4], max_members=1, memory_budget_gb=None)
    assert [len(u.jobs) for u in units] == [1, 1, 1]


def test_fill_halves_the_largest_population_until_each_process_has_one() -> None:
    jobs = [_job(i, f"seed={i}") for i in range(6)] + [_job(6, "algo.dropout=0.5")]
    units = plan(jobs, max_members=64, memory_budget_gb=None)
    assert [len(u.jobs) for u in units] == [6, 1]
    sizes = [[j.idx for j in u.jobs] for u in fill(units, 2)]
    assert sizes == [[0, 1, 2], [3, 4, 5], [6]]  # halves in place; the solo job stays
    assert [len(u.jobs) for u in fill(units, 4)] == [3, 3, 1]  # halves of 3 would be solo
    assert fill(units, 1) == units
    eight = plan([_job(i, f"seed={i}") for i in range(8)], 64, None)
    assert [len(u.jobs) for u in fill(eight, 4)] == [2, 2, 2, 2]
    assert all(u.solo_reason is None for u in fill(eight, 4))


def test_a_diverging_member_fails_its_job_and_the_others_finish(tmp_path: Path) -> None:
    # progress_gain 1e39 is a finite float that overflows float32: that member's shaped
    # rewards, then its losses, go non-finite (tests/test_population.py).
    proc = sweep(tmp_path, "div", "+algo=egac", "algo.hrlp.mode=asymmetric",
                 "algo.hrlp.progress_gain=1.0,1e39", "hydra/launcher=population")
    assert proc.returncode != 0
    assert "jobs 0, 1 as one population" in proc.stderr
    assert "non-finite" in proc.stderr and "stopping the run" in proc.stderr
    dirs = {p.name: p for p in (tmp_path / "div").iterdir() if p.is_dir()}
    good = next(d for n, d in dirs.items() if "progress_gain=1.0," in n)
    bad = next(d for n, d in dirs.items() if "progress_gain=1e+39" in n)
    assert (good / "checkpoints" / "step_000000300.pt").exists()
    assert (good / "final_eval.csv").exists()
    assert not (bad / "checkpoints" / "step_000000300.pt").exists()


def test_a_killed_population_sweep_resumes_when_run_again(tmp_path: Path) -> None:
    grid = ("+algo=egac", "seed=0,1", "train.checkpoint_interval=100",
            "hydra/launcher=population")
    ref = sweep(tmp_path, "ref", *grid)
    assert ref.returncode == 0, ref.stderr[-3000:]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    cmd = [sys.executable, "-m", "egac.train", "-m", *grid, *SHORT, "hydra.sweep.dir=cut"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 240
    while not list((tmp_path / "cut").glob("*/checkpoints/step_000000100.pt")):
        assert proc.poll() is None, "the sweep ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    again = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "has checkpoints: resuming it" in again.stderr
    a, b = analysis.load(tmp_path / "cut"), analysis.load(tmp_path / "ref")
    keys = ["run", "step", "episode"]
    ea, eb = (x.episodes.sort_values(keys, ignore_index=True) for x in (a, b))
    cols = [*keys, "env", "length", "success"]
    pd.testing.assert_frame_equal(ea[cols], eb[cols])
    # A member killed before its first checkpoint starts again, and may then train in a
    # population of its own (or solo): the same run to rounding.
    np.testing.assert_allclose(ea["return"], eb["return"], rtol=1e-4, atol=1e-4)


def test_a_gym_job_runs_solo_and_a_gym_population_is_refused() -> None:
    from egac.checks import ConfigError
    from egac.population.trainer import check_population

    gym = _job(0, "env=gym", "env.id=Pendulum-v1", algo="ddpg")
    units = plan([gym, _job(1, "env=gym", "seed=1", algo="ddpg")], 64, None)
    assert [u.solo_reason for u in units] == [
        "env.kind=gym: populations step the ARA's batched simulator, not gymnasium envs"] * 2
    with pytest.raises(ConfigError, match=r"^env\.kind: a population trains on the ARA"):
        check_population([gym.typed])
