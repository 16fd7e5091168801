"""Errors about the command line itself, raised by Hydra while it composes the config
(issue 14 item 9): one line on stderr naming the key, exit status 2 as for egac's own
checks, and no run directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.errors import CompactHydraException

from egac.compose import compose
from egac.config import composition_error


def train_cli(*args: str, cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "egac.train", *args], cwd=cwd,
                          env={**os.environ, "OMP_NUM_THREADS": "1", **env},
                          capture_output=True, text=True, timeout=120)


CASES = [
    (["+algo=ddpg", "algo.lr_actor=abc"], "algo.lr_actor: Value 'abc' of type 'str' could "
     "not be converted to Float"),
    (["+algo=ddpg", "env.num_envs=[1]"], "env.num_envs: Value '[1]' of type 'list' could not "
     "be converted to Integer"),
    (["+algo=ddpg", "algo.lr_actor=[1"], "algo.lr_actor: cannot parse the override"),
    (["+algo=dqn"], "algo: no option 'dqn', one of: ddpg, egac, sac, td3"),
]


@pytest.mark.parametrize(("args", "line"), CASES)
def test_a_hydra_error_is_one_line_naming_the_key_and_starts_no_run(
        args: list[str], line: str, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = train_cli(*args, f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(line), proc.stderr
    assert not run_dir.exists()


def test_an_unknown_algo_key_is_refused_in_one_line_by_egacs_check(tmp_path: Path) -> None:
    # The schema's algo node is open, so that a sweep over +algo= takes shared algo.*
    # overrides (README "Sweeps"): a misspelt algo key passes Hydra and egac refuses it.
    proc = train_cli("+algo=ddpg", "algo.nonexistent=1", f"hydra.run.dir={tmp_path / 'run'}",
                     cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert "algo.nonexistent: unknown key (not in the schema)" in proc.stderr


def test_hydra_full_error_still_gives_hydras_report(tmp_path: Path) -> None:
    proc = train_cli("+algo=ddpg", "algo.lr_actor=abc", cwd=tmp_path, HYDRA_FULL_ERROR="1")
    assert proc.returncode == 1
    assert "Traceback" in proc.stderr and "full_key: algo.lr_actor" in proc.stderr


@pytest.mark.parametrize(("args", "line"), CASES)
def test_composition_error_names_the_key_in_one_line(args: list[str], line: str) -> None:
    """The same line from :func:`egac.compose.compose`, for scripts and the config fuzzer."""
    with pytest.raises(CompactHydraException) as e:
        compose(args)
    msg = str(composition_error(e.value))
    assert "\n" not in msg and msg.startswith(line)


@pytest.mark.parametrize(("args", "line"), [
    (["checkpoints=x", "steps=abc"], "steps: Value 'abc' of type 'str' could not be converted "
     "to Integer"),
    (["checkpoints=x", "nosuch=1"], "nosuch: unknown key (not in the schema); check the "
     "spelling"),
])
def test_evaluate_reports_hydra_errors_in_one_line_too(args: list[str], line: str,
                                                      tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "egac.evaluate", *args], cwd=tmp_path,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == line
    assert not any(tmp_path.iterdir())
