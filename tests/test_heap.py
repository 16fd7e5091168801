"""``retain_heap``: glibc's malloc keeps freed memory for reuse (egac/heap.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from egac import heap
from egac.checks import ConfigError
from egac.compose import compose_config
from egac.population.trainer import PopulationTrainer
from egac.trainer import Trainer

TINY = ["device=cpu", "train.progress_bar=false", "train.total_steps=120",
        "env.max_episode_steps=40", "algo.actor_hidden=[32,32,32]",
        "algo.critic_state_hidden=[32]", "algo.critic_action_hidden=[32]",
        "algo.critic_joint_hidden=[32]", "algo.batch_size=32", "algo.learning_starts=64",
        "algo.buffer_size=1000", "algo.compile=false"]

PROBE = """
import ctypes, json, resource, sys
import torch
from egac import heap

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks",
                "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
if sys.argv[1] == "on":
    heap.apply_retain_heap(None)
before = libc.mallinfo2().hblks
x = torch.ones(4 << 20)  # a 16 MiB block, written
mmapped = libc.mallinfo2().hblks - before
del x

def update_like():
    # What a population's update does with its buffers: blocks of a few MiB written,
    # then all freed (8 x 4 MiB).
    xs = [torch.ones(1 << 20) for _ in range(8)]
    grown = libc.mallinfo2().arena
    del xs
    return grown - libc.mallinfo2().arena

for _ in range(3):  # the heap grows to its working size
    update_like()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
trimmed = [update_like() for _ in range(10)]
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0  # over the 10 rounds
print(json.dumps({"mmapped": mmapped, "trimmed": max(trimmed), "faults": faults,
                  "retained": heap.retained()}))
"""


def probe(setting: str) -> dict[str, float]:
    """:data:`PROBE` in a fresh interpreter (the setting is the process's for life, so
    each arm needs its own)."""
    out = subprocess.run([sys.executable, "-c", PROBE, setting], capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_freed_blocks_stay_on_the_heap_and_are_reused_without_faults() -> None:
    default, retained = probe("off"), probe("on")
    # glibc's default at a process's start: a 16 MiB block is its own mmap, handed back to
    # the kernel when freed (and a heap whose top frees tens of MiB may be trimmed: in some
    # processes every round below then faulted its 8 192 pages in again, in others not).
    assert not default["retained"] and default["mmapped"] == 1
    # retained: from the heap, which keeps what is freed, so the ten rounds together
    # fault in fewer pages than one round writes (measured: none, once one 4 MiB block's)
    assert retained["retained"] and retained["mmapped"] == 0
    assert retained["trimmed"] == 0 and retained["faults"] < 8192


def test_runs_train_with_it_and_hand_free_memory_back(monkeypatch: pytest.MonkeyPatch,
                                                      tmp_path: Path) -> None:
    events: list[tuple[str, object]] = []
    monkeypatch.setattr(heap, "apply_retain_heap",
                        lambda setting: events.append(("apply", setting)) or True)
    monkeypatch.setattr(heap, "release", lambda: events.append(("release", None)))
    for cls in (Trainer, PopulationTrainer):
        train = cls._train
        monkeypatch.setattr(cls, "_train", lambda self, train=train, name=cls.__name__: (
            events.append(("train", name)), train(self))[1])
    Trainer(compose_config(["+algo=ddpg", *TINY]), tmp_path / "solo").train()
    cfgs = [compose_config(["+algo=egac", *TINY, f"seed={s}", "retain_heap=true"])
            for s in (0, 1)]
    PopulationTrainer(cfgs, [tmp_path / "a", tmp_path / "b"]).train()
    # each run sets its config's value before it trains and hands memory back after
    assert events == [("apply", None), ("train", "Trainer"), ("release", None),
                      ("apply", True), ("train", "PopulationTrainer"), ("release", None)]


def test_without_glibc_true_is_refused_by_name_and_the_default_stays_off(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(heap, "_glibc", lambda: None)
    monkeypatch.setattr(heap, "_retained", False)
    with pytest.raises(ConfigError, match="retain_heap=true: this process's C library is "
                                          "not glibc.*set retain_heap=null or false"):
        Trainer(compose_config(["+algo=ddpg", *TINY, "retain_heap=true"]), tmp_path / "a")
    assert not (tmp_path / "a").exists()  # refused before any work
    assert heap.apply_retain_heap(None) is False
    assert heap.apply_retain_heap(False) is False
    heap.release()  # nothing to hand back: a no-op, not an error


def test_false_cannot_undo_it_and_says_so(monkeypatch: pytest.MonkeyPatch,
                                          caplog: pytest.LogCaptureFixture) -> None:
    heap.retain()
    with caplog.at_level("WARNING", logger="egac.heap"):
        assert heap.apply_retain_heap(False) is True
    assert "retain_heap=false: an earlier run in this process already set it" in caplog.text


def test_a_resumed_run_may_change_it(tmp_path: Path) -> None:
    run = tmp_path / "run"
    Trainer(compose_config(["+algo=ddpg", *TINY, "train.total_steps=80"]), run).train()
    resumed = Trainer(compose_config(["+algo=ddpg", *TINY, "retain_heap=false",
                                      f"resume={run}"]), run).train()
    assert resumed.updates > 0
