"""``python -m egac.train`` end to end: CLI messages, outputs, sweeps, checkpoints, resume."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from egac.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from egac.compose import compose_config
from egac.config import ConfigError
from egac.logger import EPISODE_COLUMNS
from egac.trainer import Callback, NonFiniteError, RunDirError, Trainer

# Small networks and short episodes: a run of a few hundred steps finishes episodes,
# updates, logs and checkpoints in a few seconds on one core.
TINY = [
    "device=cpu",
    "threads=1",
    "train.progress_bar=false",
    "train.total_steps=400",
    "train.log_interval=50",
    "train.checkpoint_interval=200",
    "env.max_episode_steps=40",
    "algo.actor_hidden=[32,32,32]",
    "algo.critic_state_hidden=[32]",
    "algo.critic_action_hidden=[32]",
    "algo.critic_joint_hidden=[32]",
    "algo.batch_size=32",
    "algo.learning_starts=64",
    "algo.buffer_size=1000",
    "algo.compile=false",  # a one-off compile of seconds for 300 updates (tests/test_functional.py)
]
# Two envs, a fractional UTD and dropout: resume must restore the batched env, the update
# accumulator and the global RNG that dropout draws from.
# Saving is left at its defaults: exact resume must not need an opt-in.
RESUME = [*TINY, "env.num_envs=2", "train.updates_per_step=0.75", "algo.dropout=0.5"]
SB3_TAGS = {"rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate",
            "train/critic_loss", "train/actor_loss", "time/fps"}


def _cli_env() -> dict[str, str]:
    return {**os.environ, "HYDRA_FULL_ERROR": "0", "OMP_NUM_THREADS": "1"}


def train_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "egac.train", *args], cwd=cwd, env=_cli_env(),
                          capture_output=True, text=True, timeout=300)


def train_cli_parallel(calls: dict[str, tuple[str, ...]], cwd: Path
                       ) -> dict[str, subprocess.CompletedProcess[str]]:
    """Run several short invocations at once (most of each is interpreter start-up)."""
    procs = {name: subprocess.Popen([sys.executable, "-m", "egac.train", *args], cwd=cwd,
                                    env=_cli_env(), stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
             for name, args in calls.items()}
    done = {}
    for name, p in procs.items():
        out, err = p.communicate(timeout=300)
        done[name] = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    return done


def scalars(run_dir: Path) -> dict[str, dict[int, float]]:
    ea = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    ea.Reload()
    return {tag: {e.step: e.value for e in ea.Scalars(tag)} for tag in ea.Tags()["scalars"]}


@pytest.fixture(scope="module")
def ddpg_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One uninterrupted run, checkpointing at 200 and 400 (with the buffer)."""
    root = tmp_path_factory.mktemp("ddpg")
    proc = train_cli("+algo=ddpg", *RESUME, f"hydra.run.dir={root / 'run'}", cwd=root)
    assert proc.returncode == 0, proc.stderr
    return root / "run"


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """In-process runs use one thread, like the CLI runs they are compared with."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def cli(tmp_path_factory: pytest.TempPathFactory
        ) -> tuple[Path, dict[str, subprocess.CompletedProcess[str]]]:
    """The invocations that stop before training, run side by side."""
    cwd = tmp_path_factory.mktemp("cli")
    calls = {
        "no_algo": ("hydra.run.dir=no_algo",),
        "cfg_job": ("+algo=sac", "--cfg", "job"),
        "help": ("--help",),
        "bad_value": ("+algo=ddpg", "algo.gamma=1.5", "hydra.run.dir=bad_value"),
    }
    return cwd, train_cli_parallel(calls, cwd)


def test_train_without_algo_says_how_to_choose(cli) -> None:  # type: ignore[no-untyped-def]
    proc = cli[1]["no_algo"]
    assert proc.returncode == 2
    assert "+algo=<name>" in proc.stderr
    assert "ddpg" in proc.stderr and "sac" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_cfg_job_and_help_work(cli) -> None:  # type: ignore[no-untyped-def]
    cwd, runs = cli
    job, helped = runs["cfg_job"], runs["help"]
    assert job.returncode == 0, job.stderr
    assert "ent_coef: auto" in job.stdout and "name: sac" in job.stdout
    assert "total_steps: 20000" in job.stdout
    assert helped.returncode == 0, helped.stderr
    assert "+algo=<name>" in helped.stdout
    assert "algo: ddpg, egac, sac" in helped.stdout  # the group's choices, not the schema nodes
    assert "_schema" not in helped.stdout
    assert "name: ???" in helped.stdout  # the config shown without a learner chosen
    assert not (cwd / "outputs").exists()


def test_bad_value_stops_before_training_naming_the_key(cli) -> None:  # type: ignore[no-untyped-def]
    cwd, runs = cli
    proc = runs["bad_value"]
    assert proc.returncode == 2
    assert "algo.gamma: must be in [0, 1], got 1.5" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (cwd / "bad_value" / "episodes.csv").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_gpu_stops_with_a_clear_message(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY, "device=cuda"])
    with pytest.raises(ConfigError, match=re.escape("device: 'cuda' was asked for but")):
        Trainer(cfg, tmp_path)
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------- outputs
def test_run_writes_sb3_scalars_hparams_episodes_and_checkpoints(ddpg_run: Path) -> None:
    tags = scalars(ddpg_run)
    assert tags.keys() >= SB3_TAGS
    assert max(tags["train/critic_loss"]) == 400
    assert min(tags["time/fps"].values()) > 0
    ea = EventAccumulator(str(ddpg_run))
    ea.Reload()
    hp = ea.PluginTagToContent("hparams")
    assert "_hparams_/session_start_info" in hp
    assert b"algo.lr_actor" in hp["_hparams_/session_start_info"]

    episodes = pd.read_csv(ddpg_run / "episodes.csv")
    assert tuple(episodes.columns) == EPISODE_COLUMNS
    assert len(episodes) == 400 // 40  # two envs, truncated at 40 steps, no successes
    assert (episodes["length"] <= 40).all()
    assert episodes["episode"].tolist() == list(range(len(episodes)))
    assert set(episodes["env"]) == {0, 1}
    assert episodes["step"].is_monotonic_increasing

    ckpts = sorted(p.name for p in (ddpg_run / "checkpoints").iterdir())
    assert ckpts == ["step_000000200.pt", "step_000000400.pt"]  # no temp files left
    assert latest_checkpoint(ddpg_run).name == "step_000000400.pt"
    assert (ddpg_run / ".hydra" / "config.yaml").exists()


def test_multirun_names_run_dirs_from_the_overrides(tmp_path: Path) -> None:
    settings = [o for o in TINY if not o.startswith(("train.total_steps", "train.checkpoint"))]
    settings += ["train.total_steps=100", "train.checkpoint_interval=0"]
    # The test's speed-ups stay out of the names too (a name is limited to 255 bytes).
    hidden = ",".join(o.split("=")[0] for o in settings)
    proc = train_cli("-m", "+algo=sac", "seed=0,1", *settings, "hydra.sweep.dir=sweep",
                     f"hydra.job.config.override_dirname.exclude_keys=[{hidden}]", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    expected = ["+algo=sac,seed=0", "+algo=sac,seed=1"]
    assert sorted(p.name for p in (tmp_path / "sweep").iterdir() if p.is_dir()) == expected
    for name in expected:
        run = tmp_path / "sweep" / name
        assert "train/ent_coef" in scalars(run)
        assert (run / "checkpoints" / "step_000000100.pt").exists()
        assert (run / "episodes.csv").exists()


def test_multirun_over_algos_takes_shared_algo_overrides(tmp_path: Path) -> None:
    """``-m +algo=a,b algo.key=v``: Hydra applies ``algo.key`` to the sweep's own config,
    composed before any learner is chosen; every job must still get it."""
    settings = [o for o in TINY if not o.startswith(("train.total_steps", "train.checkpoint"))]
    settings += ["train.total_steps=100", "train.checkpoint_interval=0", "algo.dropout=0.5"]
    proc = train_cli("-m", "+algo=ddpg,sac,egac", *settings, "hydra.sweep.dir=sweep",
                     "hydra.sweep.subdir=${hydra.job.num}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = sorted((tmp_path / "sweep").glob("[0-9]"))
    seen = {}
    for job in jobs:
        algo = load_checkpoint(job / "checkpoints" / "step_000000100.pt")["config"]["algo"]
        seen[algo["name"]] = (algo["dropout"], algo["compile"], algo["actor_hidden"])
    assert seen == {name: (0.5, False, [32, 32, 32]) for name in ("ddpg", "sac", "egac")}


def test_algo_override_without_algo_says_how_to_choose(tmp_path: Path) -> None:
    proc = train_cli("algo.compile=false", "hydra.run.dir=run", cwd=tmp_path)
    assert proc.returncode == 2
    assert "no learner chosen" in proc.stderr and "+algo=<name>" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "run" / "episodes.csv").exists()


def test_fresh_run_refuses_a_used_run_dir(ddpg_run: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in ddpg_run.rglob("*") if p.is_file()}
    cfg = compose_config(["+algo=ddpg", *RESUME])
    with pytest.raises(FileExistsError, match="already holds another run's results"):
        Trainer(cfg, ddpg_run)
    assert {p: p.stat().st_mtime_ns for p in ddpg_run.rglob("*") if p.is_file()} == before


def _immutable(path: Path) -> bool:
    """``chattr +i path``: unwritable even for root (permission bits are not); False where
    the filesystem or the container does not allow it."""
    return subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0


def test_unwritable_run_dirs_stop_before_any_work_in_one_line(tmp_path: Path) -> None:
    (tmp_path / "a_file").write_text("")
    (tmp_path / "ckpt_is_a_file").mkdir()
    (tmp_path / "ckpt_is_a_file" / "checkpoints").write_text("")
    calls = {"under_a_file": tmp_path / "a_file" / "run",
             "ckpt_is_a_file": tmp_path / "ckpt_is_a_file"}
    expected = {"under_a_file": f"{tmp_path / 'a_file' / 'run'}: not writable",
                "ckpt_is_a_file": f"{tmp_path / 'ckpt_is_a_file' / 'checkpoints'}: not "
                                  "writable (a file is where this directory must be)"}
    for name in ("read_only", "ckpt_read_only"):
        (tmp_path / name / "checkpoints").mkdir(parents=True)
    locked = [p for p in (tmp_path / "read_only", tmp_path / "ckpt_read_only" / "checkpoints")
              if _immutable(p)]
    try:
        for path in locked:
            name = path.relative_to(tmp_path).parts[0]
            calls[name] = tmp_path / name
            expected[name] = f"{path}: not writable (Operation not permitted)"
        procs = train_cli_parallel({name: ("+algo=ddpg", *TINY, f"hydra.run.dir={d}")
                                    for name, d in calls.items()}, cwd=tmp_path)
    finally:
        for path in locked:
            subprocess.run(["chattr", "-i", str(path)], check=True)
    for name, proc in procs.items():
        assert proc.returncode == 1, (name, proc.stderr[-2000:])
        assert expected[name] in proc.stderr, name
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert not (calls[name] / "episodes.csv").exists()
    if len(locked) < 2:
        pytest.skip("chattr +i is not allowed here: only the file-in-the-way cases ran")


def test_the_trainer_checks_its_checkpoint_dir_before_the_first_episode(tmp_path: Path) -> None:
    """In process (and in sweeps, where Hydra's callback does not run) the trainer itself
    refuses, instead of failing at the first checkpoint with episodes.csv written."""
    (tmp_path / "checkpoints").write_text("")
    with pytest.raises(RunDirError, match=re.escape(f"{tmp_path / 'checkpoints'}: not writable")):
        Trainer(compose_config(["+algo=ddpg", *TINY]), tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoints"]


def test_a_refused_resume_leaves_the_run_dir_as_it_was(ddpg_run: Path, tmp_path: Path) -> None:
    import shutil

    run = tmp_path / "run"
    shutil.copytree(ddpg_run, run)

    def contents() -> dict[Path, tuple[bytes, int]]:
        return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in run.rglob("*")
                if p.is_file()}

    before = contents()
    assert run / ".hydra" / "config.yaml" in before
    proc = train_cli("+algo=ddpg", *RESUME, "env.num_envs=4", "algo.gamma=0.5",
                     f"resume={run}", f"hydra.run.dir={run}", cwd=tmp_path)
    assert proc.returncode == 1
    assert "written for env.num_envs=2, this run is env.num_envs=4" in proc.stderr
    assert contents() == before


# --------------------------------------------------------------------------- resume
def test_resumed_run_matches_the_uninterrupted_one(ddpg_run: Path, tmp_path: Path) -> None:
    ckpt = ddpg_run / "checkpoints" / "step_000000200.pt"
    proc = train_cli("+algo=ddpg", *RESUME, f"resume={ckpt}", f"hydra.run.dir={tmp_path}/b",
                     cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    full, resumed = scalars(ddpg_run), scalars(tmp_path / "b")
    compared = 0
    for tag, series in resumed.items():
        if tag.startswith("time/") and tag != "time/episodes":
            continue
        assert min(series) > 200
        for step, value in series.items():
            assert value == full[tag][step], (tag, step)
            compared += 1
    assert compared > 20 and resumed.keys() >= SB3_TAGS - {"time/fps"}

    a = pd.read_csv(ddpg_run / "episodes.csv").drop(columns="wall_time")
    b = pd.read_csv(tmp_path / "b" / "episodes.csv").drop(columns="wall_time")
    pd.testing.assert_frame_equal(a[a.step > 200].reset_index(drop=True), b)

    end_a = load_checkpoint(ddpg_run / "checkpoints" / "step_000000400.pt")["state"]
    end_b = load_checkpoint(tmp_path / "b")["state"]
    for k, v in end_a["learner"]["actor"].items():
        assert torch.equal(v, end_b["learner"]["actor"][k]), k
    assert torch.equal(end_a["rng"]["torch"], end_b["rng"]["torch"])


def test_checkpoints_hold_the_filled_buffer_rows_by_default(ddpg_run: Path) -> None:
    buf = load_checkpoint(ddpg_run / "checkpoints" / "step_000000200.pt")["state"]["buffer"]
    assert buf["size"] == 200 and buf["capacity"] == 1000
    assert buf["obs"].shape[0] == 200  # the filled rows, not the whole capacity


def test_without_the_buffer_a_resume_refills_it_and_warns(tmp_path: Path,
                                                          caplog: pytest.LogCaptureFixture
                                                          ) -> None:
    lean = ["+algo=ddpg", *RESUME, "train.save_buffer=false"]
    first = Trainer(compose_config([*lean, "train.total_steps=200"]), tmp_path).train()
    assert load_checkpoint(first.last_checkpoint)["state"]["buffer"] is None
    with caplog.at_level("WARNING", logger="egac.trainer"):
        resumed = Trainer(compose_config([*lean, f"resume={first.last_checkpoint}"]),
                          tmp_path / "b")
    assert "holds no replay buffer" in caplog.text and resumed.buffer.size == 0


def test_resume_into_its_own_run_dir_continues_the_tables(ddpg_run: Path, tmp_path: Path) -> None:
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(ddpg_run, run)
    cfg = compose_config([
        "+algo=ddpg", *RESUME, f"resume={run / 'checkpoints' / 'step_000000200.pt'}"])
    Trainer(cfg, run).train()
    a = pd.read_csv(ddpg_run / "episodes.csv").drop(columns="wall_time")
    b = pd.read_csv(run / "episodes.csv").drop(columns="wall_time")
    pd.testing.assert_frame_equal(a, b)  # rows after 200 rewritten once, not duplicated
    # TensorBoard shows one continuous curve: the stopped run's events after 200 are purged.
    full, continued = scalars(ddpg_run), scalars(run)
    for tag in SB3_TAGS - {"time/fps"}:
        assert continued[tag] == full[tag], tag


@pytest.mark.parametrize("cut", [1, 12])
def test_a_torn_last_row_is_dropped_on_resume(ddpg_run: Path, tmp_path: Path, cut: int) -> None:
    """A kill mid-write leaves a partial row: a cut 1 byte into a row leaves its step's
    first digit, which reads as a step before the checkpoint (the bug: the resumed run's
    first row was glued onto it); 12 cuts inside the return."""
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(ddpg_run, run)
    table = run / "episodes.csv"
    text = table.read_bytes()
    lines = text.splitlines(keepends=True)
    first_after = next(i for i, row in enumerate(lines[1:], 1) if int(row.split(b",")[0]) > 200)
    torn = b"".join(lines[:first_after + 1])[:-len(lines[first_after]) + cut]
    table.write_bytes(torn)
    cfg = compose_config([
        "+algo=ddpg", *RESUME, f"resume={run / 'checkpoints' / 'step_000000200.pt'}"])
    Trainer(cfg, run).train()
    a = pd.read_csv(ddpg_run / "episodes.csv").drop(columns="wall_time")
    b = pd.read_csv(table).drop(columns="wall_time")
    pd.testing.assert_frame_equal(a, b)


class StopAt(Callback):
    """Stops the run at ``step``; records what the other hooks saw."""

    def __init__(self, step: int | None = None) -> None:
        self.step, self.logs, self.checkpoints = step, [], []
        self.steps_seen = 0

    def on_step(self, trainer: Trainer) -> bool | None:
        self.steps_seen += 1
        return self.step is None or trainer.global_step < self.step

    def on_log(self, trainer: Trainer, scalars: dict[str, float]) -> None:
        self.logs.append((trainer.global_step, dict(scalars)))

    def on_checkpoint(self, trainer: Trainer, path: Path) -> None:
        assert path.is_file()
        self.checkpoints.append(path.name)


def test_callbacks_see_logs_and_checkpoints_of_a_whole_run(tmp_path: Path) -> None:
    watch = StopAt()
    result = Trainer(compose_config(["+algo=ddpg", *RESUME]), tmp_path, [watch]).train()
    assert not result.stopped_early and result.global_step == 400
    assert watch.steps_seen == 200  # two envs: 200 iterations of 2 steps
    assert [s for s, _ in watch.logs] == list(range(50, 401, 50))
    assert watch.logs[-1][1]["time/episodes"] == result.episodes
    assert SB3_TAGS - {"train/actor_loss"} <= watch.logs[-1][1].keys()
    assert watch.checkpoints == ["step_000000200.pt", "step_000000400.pt"]


def test_a_callback_stops_with_a_checkpoint_that_resume_continues(ddpg_run: Path,
                                                                   tmp_path: Path) -> None:
    """Stopped at step 120 (no log or checkpoint step), then resumed to 400: the same run as
    the uninterrupted one."""
    stop = StopAt(120)
    result = Trainer(compose_config(["+algo=ddpg", *RESUME]), tmp_path, [stop]).train()
    assert result.stopped_early and result.global_step == 120
    assert result.last_checkpoint == tmp_path / "checkpoints" / "step_000000120.pt"
    assert stop.checkpoints == ["step_000000120.pt"] and stop.logs[-1][0] == 100
    resumed = Trainer(compose_config(["+algo=ddpg", *RESUME,
                                      f"resume={result.last_checkpoint}"]), tmp_path).train()
    assert not resumed.stopped_early and resumed.global_step == 400
    end_a = load_checkpoint(ddpg_run / "checkpoints" / "step_000000400.pt")["state"]
    end_b = load_checkpoint(resumed.last_checkpoint)["state"]
    for k, v in end_a["learner"]["actor"].items():
        assert torch.equal(v, end_b["learner"]["actor"][k]), k
    a = pd.read_csv(ddpg_run / "episodes.csv").drop(columns="wall_time")
    b = pd.read_csv(tmp_path / "episodes.csv").drop(columns="wall_time")
    pd.testing.assert_frame_equal(a, b)


def test_missing_truncated_and_mismatched_checkpoints(ddpg_run: Path, tmp_path: Path) -> None:
    good = ddpg_run / "checkpoints" / "step_000000200.pt"
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "nope.pt")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=re.escape(
            f"checkpoint {cut}: file is truncated or not a torch checkpoint")):
        load_checkpoint(cut)
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="file is truncated or not a torch checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(CheckpointError, match="holds no step_"):
        load_checkpoint(tmp_path)

    def trainer(*overrides: str) -> Trainer:
        cfg = compose_config([*RESUME, f"resume={good}", *overrides])
        return Trainer(cfg, tmp_path / "new")

    with pytest.raises(CheckpointError, match=re.escape(
            f"checkpoint {good} was written for algo=ddpg, this run is algo=sac")):
        trainer("+algo=sac")
    with pytest.raises(CheckpointError, match=re.escape(
            "written for env.num_envs=2, this run is env.num_envs=3")):
        trainer("+algo=ddpg", "env.num_envs=3")
    with pytest.raises(CheckpointError, match=re.escape(
            "learner state does not fit this run (changed config keys: algo.actor_hidden)")):
        trainer("+algo=ddpg", "algo.actor_hidden=[16,16,16]")
    with pytest.raises(CheckpointError, match="nothing left to train"):
        trainer("+algo=ddpg", "train.total_steps=200")


class _Payload:
    """Anything but tensors and plain containers."""


def test_checkpoints_load_without_unpickling_code(tmp_path: Path) -> None:
    evil = tmp_path / "evil.pt"
    torch.save({"format": "egac-checkpoint", "version": 1, "meta": {}, "config": {},
                "state": {"x": _Payload()}}, evil)
    with pytest.raises(CheckpointError, match="refusing to unpickle"):
        load_checkpoint(evil)


def test_checkpoint_writes_are_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "step_000000001.pt"
    save_checkpoint(path, {"algo": "ddpg"}, {}, {"w": torch.ones(3)})
    before = path.read_bytes()

    def crash(obj: object, f: object) -> None:
        f.write(b"half a checkpoint")  # type: ignore[attr-defined]
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"algo": "ddpg"}, {}, {"w": torch.zeros(3)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


# --------------------------------------------------------------------------- divergence
@pytest.mark.parametrize("poison", ["loss", "parameter"])
def test_non_finite_stops_the_run_and_keeps_the_last_good_checkpoint(
        tmp_path: Path, poison: str) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY, "train.total_steps=300",
                                                "train.checkpoint_interval=100"])
    trainer = Trainer(cfg, tmp_path)
    update = trainer.learner.update

    def diverging(batch, step):  # type: ignore[no-untyped-def]
        metrics = update(batch, step)
        if poison == "loss" and step > 130:
            metrics["critic_loss"] = torch.tensor(float("nan"))
        if poison == "parameter" and step == 150:  # after this update's (finite) losses
            with torch.no_grad():
                next(trainer.learner.actor.parameters()).fill_(float("inf"))
        return metrics

    trainer.learner.update = diverging
    with pytest.raises(NonFiniteError) as e:
        trainer.train()
    what = "train/critic_loss" if poison == "loss" else "learner.actor."
    assert what in str(e.value) and "at step 150" in str(e.value)
    assert "step_000000100.pt" in str(e.value)
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step_000000100.pt"]
    load_checkpoint(tmp_path / "checkpoints" / "step_000000100.pt")  # still readable
    assert (tmp_path / "episodes.csv").exists()


# --------------------------------------------------------------------------- the run's result
def test_a_run_ends_with_the_policy_beside_random_and_the_encourager(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY, "train.final_eval_episodes=8"])
    with caplog.at_level("INFO", logger="egac.trainer"):
        result = Trainer(cfg, tmp_path).train()
    assert set(result.final_eval) == {"policy", "random", "encourager"}
    table = pd.read_csv(tmp_path / "final_eval.csv")
    assert list(table["policy"]) == ["policy", "random", "encourager"]
    assert (table["episodes"] == 8).all() and (table["step"] == 400).all()
    # The encourager alone solves the task (tests/test_guide.py); its row says so.
    enc = table.set_index("policy").loc["encourager"]
    assert enc["success_rate"] == 1.0 and enc["final_error"] <= 0.05
    assert enc["ep_len"] == pytest.approx(result.final_eval["encourager"]["length"])
    logged = scalars(tmp_path)
    for tag in ("eval/success_rate", "eval/final_error", "eval/ep_len",
                "eval/random/success_rate", "eval/encourager/final_error"):
        assert list(logged[tag]) == [400], tag
    assert "final evaluation at step 400" in caplog.text and "encourager" in caplog.text


def test_final_eval_episodes_zero_skips_the_evaluation(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY, "train.total_steps=100",
                          "train.final_eval_episodes=0"])
    assert Trainer(cfg, tmp_path).train().final_eval is None
    assert not (tmp_path / "final_eval.csv").exists()
    assert not any(t.startswith("eval/") for t in scalars(tmp_path))


def _compiled_trainer(tmp_path: Path, compiled: Callable[..., Any]) -> Trainer:
    """A trainer with algo.compile=true whose compiled update is ``compiled`` (not a real
    compile of tens of seconds: what is tested is what the trainer says around it)."""
    cfg = compose_config(["+algo=ddpg", *TINY, "algo.compile=true", "train.total_steps=100",
                          "train.final_eval_episodes=0"])
    trainer = Trainer(cfg, tmp_path)
    trainer.learner._step._compiled = compiled
    return trainer


def test_the_first_compiled_update_is_announced_and_timed(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    trainer = _compiled_trainer(tmp_path, lambda *args: trainer.learner._step._fn(*args))
    with caplog.at_level("INFO", logger="egac.trainer"):
        trainer.train()
    said = [r.getMessage() for r in caplog.records]
    start = said.index("compiling the update (one-off, ~30 s; algo.compile=false skips it)")
    assert re.fullmatch(r"compiled the update in \d+\.\d s", said[start + 1])
    assert sum(m.startswith("compiling") for m in said) == 1  # once, not per update
    assert trainer.learner.compile_seconds is not None


def test_a_failed_compile_is_reported_and_the_run_goes_on(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    def failing(*args: Any) -> Any:
        # What dynamo raises for a graph it cannot capture (fullgraph): a compile error,
        # which the step answers with the uncompiled update.
        raise torch._dynamo.exc.Unsupported("no compiler here")

    trainer = _compiled_trainer(tmp_path, failing)
    with caplog.at_level("INFO"):
        result = trainer.train()
    assert result.updates > 0 and "no compiler here" in caplog.text
    assert re.search(r"the update runs uncompiled \(\d+\.\d s\)", caplog.text)


def test_a_diverging_simulation_stops_the_run_blaming_the_env_settings(tmp_path: Path) -> None:
    # Settings that pass validation can still diverge (the servo check is necessary, not
    # sufficient): a blown-up joint state must be named as such, not as a critic loss.
    cfg = compose_config(["+algo=ddpg", *TINY])
    trainer = Trainer(cfg, tmp_path)
    step = trainer.env.step

    def blowing_up(action):  # type: ignore[no-untyped-def]
        out = step(action)
        if trainer.global_step >= 120:  # through the state, as either ARA env holds it
            state = trainer.env.state_dict()
            state["qd"].fill_(float("inf"))
            trainer.env.load_state_dict(state)
        return out

    trainer.env.step = blowing_up
    with pytest.raises(NonFiniteError) as e:
        trainer.train()
    msg = str(e.value)
    assert msg.startswith("the simulation diverged (non-finite joint state): "
                          "env.servo.omega=30, env.servo.zeta=1")
    assert "env.substeps=10 (h = 0.005 s)" in msg and "at step 150" in msg
