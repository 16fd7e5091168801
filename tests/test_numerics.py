"""``flush_denormal``: flush-to-zero on every thread torch computes in (egac/numerics.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from egac import numerics
from egac.checks import ConfigError
from egac.compose import compose_config
from egac.config import to_primitive
from egac.population.sweep import group_key
from egac.population.trainer import PopulationTrainer, train_population
from egac.trainer import Trainer

TINY = ["device=cpu", "train.progress_bar=false", "train.total_steps=300",
        "env.max_episode_steps=40", "algo.actor_hidden=[32,32,32]",
        "algo.critic_state_hidden=[32]", "algo.critic_action_hidden=[32]",
        "algo.critic_joint_hidden=[32]", "algo.batch_size=32", "algo.learning_starts=64",
        "algo.buffer_size=1000", "algo.compile=false"]


@pytest.fixture(autouse=True)
def leave_it_off() -> Iterator[None]:
    """Every test leaves this process's threads without the mode, as pytest started them
    (hypothesis refuses to draw floats in a process that flushes subnormals)."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(max(n, 2))
    numerics.set_flush_denormal(False)
    torch.set_num_threads(n)


def subnormal(*shape: int) -> torch.Tensor:
    """The smallest fp32 subnormal (bits 0x00000001), made without float arithmetic."""
    return torch.ones(shape, dtype=torch.int32).view(torch.float32)


def zero_bits(t: torch.Tensor) -> bool:
    return bool((t.view(torch.int32) == 0).all())  # a float compare would flush too


def start_pool(threads: int) -> None:
    """Start torch's intra-op threads before the mode is set, as a notebook would."""
    torch.set_num_threads(threads)
    subnormal(threads, 1 << 16).mul_(1.0)


def test_it_reaches_intra_op_threads_that_started_before_it() -> None:
    start_pool(2)
    numerics.set_flush_denormal(False)
    torch.set_flush_denormal(True)  # torch's own call: the calling thread only
    assert numerics.flushing() == [True, False]
    numerics.set_flush_denormal(True)
    assert numerics.flushing() == [True, True]
    # the OpenMP team runs the elementwise ops and MKL's products alike
    assert zero_bits(subnormal(2, 1 << 16).mul_(1.0))
    assert zero_bits(subnormal(512, 512) @ torch.ones(512, 512))
    numerics.set_flush_denormal(False)
    assert numerics.flushing() == [False, False]
    assert not zero_bits(subnormal(512, 512) @ torch.ones(512, 512))


def _mode_while_training(monkeypatch: pytest.MonkeyPatch, cls: type) -> None:
    """``cls.train()`` returns the mode its loop (``_train``) computes in, not training."""
    monkeypatch.setattr(cls, "_train", lambda self: numerics.flushing())


def test_a_run_trains_in_its_configs_mode_and_leaves_the_process_as_it_was(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _mode_while_training(monkeypatch, Trainer)
    start_pool(2)  # torch's threads, which egac.train.start sets from `threads`
    numerics.set_flush_denormal(False)

    def trained(*overrides: str) -> list[bool]:
        run = tmp_path / str(len(list(tmp_path.iterdir())))
        return Trainer(compose_config(["+algo=ddpg", *TINY, *overrides]), run).train()

    assert trained() == [True, True]  # the default, where this CPU (x86) has it
    assert numerics.flushing() == [False, False]  # as before the run
    assert trained("flush_denormal=true") == [True, True]
    assert trained("flush_denormal=false") == [False, False]
    numerics.set_flush_denormal(True)  # a process that flushes already
    assert trained("flush_denormal=false") == [False, False]
    assert numerics.flushing() == [True, True]


def test_a_real_run_restores_the_mode_after_training(tmp_path: Path) -> None:
    result = Trainer(compose_config(["+algo=ddpg", *TINY, "train.total_steps=100"]),
                     tmp_path).train()
    assert result.updates > 0 and numerics.flushing() == [False] * torch.get_num_threads()


def test_a_population_trains_in_its_members_mode(monkeypatch: pytest.MonkeyPatch,
                                                tmp_path: Path) -> None:
    _mode_while_training(monkeypatch, PopulationTrainer)
    on = [compose_config(["+algo=egac", *TINY, f"seed={s}"]) for s in (0, 1)]
    threads = torch.get_num_threads()
    assert PopulationTrainer(on, [tmp_path / "a", tmp_path / "b"]).train() == [True] * threads
    assert numerics.flushing() == [False] * threads
    off = compose_config(["+algo=egac", *TINY, "seed=2", "flush_denormal=false"])
    with pytest.raises(ConfigError, match=r"flush_denormal: members of a population must "
                                          r"share it \(member 0: None, member 1: False\)"):
        train_population([on[0], off], [tmp_path / "c", tmp_path / "d"])
    # so the launcher plans such jobs into two populations
    assert group_key(to_primitive(on[0])) == group_key(to_primitive(on[1]))
    assert group_key(to_primitive(on[0])) != group_key(to_primitive(off))


def test_without_the_mode_true_is_refused_by_name_and_the_default_leaves_it_off(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    numerics.set_flush_denormal(False)  # what such a CPU computes in
    monkeypatch.setattr(torch, "set_flush_denormal", lambda mode: False)
    with pytest.raises(ConfigError, match="flush_denormal: this CPU has no flush-to-zero "
                                          "mode.*set flush_denormal=false"):
        Trainer(compose_config(["+algo=ddpg", *TINY, "flush_denormal=true"]), tmp_path / "a")
    assert not (tmp_path / "a").exists()
    with caplog.at_level("WARNING", logger="egac.numerics"):
        assert numerics.apply_flush_denormal(None) is False
    assert "flush_denormal=null: left off (this CPU has no flush-to-zero mode" in caplog.text


def test_threads_it_cannot_reach_are_named(monkeypatch: pytest.MonkeyPatch,
                                           caplog: pytest.LogCaptureFixture) -> None:
    start_pool(2)
    numerics.set_flush_denormal(False)
    monkeypatch.setattr(numerics, "_openmp_runtimes", list)
    with pytest.raises(ConfigError, match=r"flush_denormal=true: intra-op threads \[1\] of 2 "
                                          r"did not take it.*set threads=1"):
        numerics.check_flush_denormal(True)  # as a run with flush_denormal=true would
    assert numerics.flushing() == [False, False]  # the calling thread put back too
    with caplog.at_level("WARNING", logger="egac.numerics"):
        assert numerics.apply_flush_denormal(None) is False  # the default: off, and says so
    assert numerics.flushing() == [False, False]
    assert "left off (intra-op threads [1] of 2 did not take it" in caplog.text
