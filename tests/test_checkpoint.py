"""Checkpoints carry a digest of their bytes: damage is refused by name, and a run dir
falls back to its newest intact checkpoint (egac/checkpoint.py)."""

from __future__ import annotations

import io
import logging
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from egac.checkpoint import (
    CheckpointError,
    checkpoint_path,
    load_checkpoint,
    save_checkpoint,
    seal,
    unseal,
)

META = {"algo": "ddpg", "obs_dim": 9, "act_dim": 3, "num_envs": 1, "global_step": 0}


def write(run_dir: Path, step: int, scale: float = 1.0) -> Path:
    state = {"learner": {"w": scale * torch.arange(256, dtype=torch.float32).reshape(16, 16),
                         "steps": torch.tensor(step)}, "note": "x"}
    return save_checkpoint(checkpoint_path(run_dir, step), {**META, "global_step": step},
                           {"seed": 0}, state)


def tensor_offset(path: Path) -> int:
    """Where the weight tensor's bytes start in the file (its value 1.0 at index 1)."""
    return path.read_bytes().index(torch.tensor([1.0, 2.0]).numpy().tobytes())


def test_a_saved_checkpoint_loads_with_torch_load_and_ours(tmp_path: Path) -> None:
    path = write(tmp_path, 10)
    plain = torch.load(path, weights_only=True)  # still an ordinary torch file
    ours = load_checkpoint(path)
    assert torch.equal(plain["state"]["learner"]["w"], ours["state"]["learner"]["w"])
    assert ours["version"] == 2


def test_bytes_overwritten_inside_a_tensor_are_refused_naming_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, 10)
    data = bytearray(path.read_bytes())
    at = tensor_offset(path)
    data[at:at + 16] = b"\x11" * 16  # what torch.load alone does not notice
    path.write_bytes(bytes(data))
    torch.load(path, weights_only=True)
    with pytest.raises(CheckpointError, match=rf"{path.name}: damaged .*digest"):
        load_checkpoint(path)


def test_a_run_dir_falls_back_to_its_newest_intact_checkpoint(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    write(tmp_path, 10)
    good = write(tmp_path, 20)
    bad = write(tmp_path, 30)
    bad.write_bytes(bad.read_bytes()[:-100])  # truncated
    with caplog.at_level(logging.WARNING, logger="egac.checkpoint"):
        ckpt = load_checkpoint(tmp_path)
    assert ckpt["path"] == str(good)
    assert f"using {good}" in caplog.text and bad.name in caplog.text
    # Named directly, the damaged file is refused, not replaced.
    with pytest.raises(CheckpointError, match=bad.name):
        load_checkpoint(bad)


def test_a_run_dir_without_an_intact_checkpoint_is_refused(tmp_path: Path) -> None:
    for step in (10, 20):
        p = write(tmp_path, step)
        p.write_bytes(b"junk" + p.read_bytes()[4:])
    with pytest.raises(CheckpointError, match="none of its 2 checkpoints is intact"):
        load_checkpoint(tmp_path)


def test_version_1_checkpoints_load_with_a_warning(tmp_path: Path,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "old.pt"
    torch.save({"format": "egac-checkpoint", "version": 1, "meta": META, "config": {},
                "state": {}}, path)
    with caplog.at_level(logging.WARNING, logger="egac.checkpoint"):
        assert load_checkpoint(path)["version"] == 1
    assert "has no digest" in caplog.text


def test_seal_refuses_what_is_not_torch_save_output() -> None:
    with pytest.raises(ValueError, match="expected a zip archive"):
        seal(b"not a zip archive at all, just bytes")


@pytest.fixture(scope="module")
def sealed() -> bytes:
    buf = io.BytesIO()
    torch.save({"w": torch.randn(64, 64), "meta": {"a": 1}}, buf)
    return seal(buf.getvalue())


def refused(data: bytes) -> bool:
    try:
        body = unseal(data)
    except ValueError:
        return True
    return body is None  # no digest: a version-2 checkpoint without one is refused


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_every_flipped_byte_and_every_truncation_is_detected(sealed: bytes,
                                                             data: st.DataObject) -> None:
    n = len(sealed)
    offset = data.draw(st.integers(0, n - 1), label="offset")
    flip = data.draw(st.integers(1, 255), label="xor")
    damaged = bytearray(sealed)
    damaged[offset] ^= flip
    assert refused(bytes(damaged)), f"flip at {offset} of {n}"
    cut = data.draw(st.integers(0, n - 1), label="cut")
    assert refused(sealed[:cut]), f"truncated at {cut} of {n}"
    assert not refused(sealed)


def test_a_write_clears_the_temporary_files_of_killed_writes(tmp_path: Path) -> None:
    first = write(tmp_path, 10)
    stale = first.parent / ".step_000000020.pt.tmp-99999"  # a writer killed mid-write
    stale.write_bytes(b"half a checkpoint")
    write(tmp_path, 20)
    assert not stale.exists()
    assert sorted(p.name for p in first.parent.iterdir()) == ["step_000000010.pt",
                                                              "step_000000020.pt"]


def test_the_cleanup_keeps_the_temporary_file_of_a_live_writer(tmp_path: Path) -> None:
    import subprocess
    import sys

    write(tmp_path, 10)
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        ckpts = tmp_path / "checkpoints"
        theirs = ckpts / f".step_000000030.pt.tmp-{live.pid}"  # another process mid-write
        theirs.write_bytes(b"being written")
        write(tmp_path, 20)
        assert theirs.exists()
    finally:
        live.kill()
        live.wait()
    write(tmp_path, 40)  # that writer is gone now: its file is stale
    assert not theirs.exists()


def test_a_generator_state_of_another_device_type_reseeds_deterministically(
        caplog: pytest.LogCaptureFixture) -> None:
    from egac.generators import load_generator_state

    cuda_like = torch.arange(16, dtype=torch.uint8)  # a CUDA (Philox) state is 16 bytes
    draws = []
    for _ in range(2):
        g = torch.Generator()
        with caplog.at_level(logging.WARNING, logger="egac.generators"):
            load_generator_state(g, cuda_like, "test learner")
        draws.append(torch.rand(4, generator=g))
    assert torch.equal(draws[0], draws[1])
    assert "test learner: the checkpoint's generator state was written on another device" \
        in caplog.text
    same = torch.Generator().manual_seed(3)
    g = torch.Generator()
    load_generator_state(g, same.get_state(), "x")  # the same device type: restored exactly
    assert torch.equal(torch.rand(4, generator=g), torch.rand(4, generator=same))
    with pytest.raises(RuntimeError):  # the right size but not a valid state: not masked
        load_generator_state(torch.Generator(), torch.zeros(5056, dtype=torch.uint8), "x")
