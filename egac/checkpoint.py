"""Checkpoints: what a run needs to continue, written atomically, read without unpickling code.

A checkpoint is one ``torch.save`` file of tensors and plain containers only (dicts, lists,
tuples, numbers, strings), so it loads with ``torch.load(weights_only=True)``: opening a
checkpoint from elsewhere cannot run code. Its top level::

    {"format": "egac-checkpoint", "version": 2,
     "meta":   {"algo", "obs_dim", "act_dim", "num_envs", "global_step", ...},
     "config": the run's composed config as plain containers,
     "state":  {"trainer", "learner", "env", "buffer" (or None), "logger", "rng"}}

What goes into ``state`` is declared in one place, :meth:`egac.trainer.Trainer.state_dict`.

Integrity: ``torch.save`` writes a zip archive, and ``torch.load`` does not notice bytes
overwritten inside a tensor's data. So the archive's comment field (the last bytes of the
file, which zip readers and ``torch.load`` ignore) holds ``egac-sha256:<hex>``, the SHA-256
of every byte before it: any changed, missing or added byte is refused on load, naming the
file, and ``resume=<run dir>`` falls back to the newest intact checkpoint, saying which one
it used. Version-1 checkpoints (before the digest) still load, with a warning that they
cannot be verified.

Writes go to a temporary file in the same directory, are fsynced and then renamed over
the target (``os.replace``), so a crash mid-write never leaves a half-written checkpoint
under a checkpoint's name: the last good one stays readable.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import pickle
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

log = logging.getLogger(__name__)

FORMAT = "egac-checkpoint"
VERSION = 2
READABLE_VERSIONS = (1, 2)
"""Version 1 has no digest; it loads with a warning."""
CHECKPOINT_DIR = "checkpoints"
_STEP_FILE = re.compile(r"step_(\d+)\.pt")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used for this run; the message names the file."""


def checkpoint_path(run_dir: str | Path, step: int) -> Path:
    """``<run_dir>/checkpoints/step_<step>.pt`` (zero-padded, so names sort by step)."""
    return Path(run_dir) / CHECKPOINT_DIR / f"step_{step:09d}.pt"


_PLAIN = (int, float, bool, str, type(None))


def check_plain(tree: Any, where: str = "checkpoint") -> None:
    """Raise ``TypeError`` naming the first value ``weights_only`` loading would refuse.

    Allowed: tensors, dicts, lists, tuples and exact ``int/float/bool/str/None`` (a ``str``
    subclass such as ``torch.__version__`` is a pickled class, so it is refused too).
    """
    if isinstance(tree, torch.Tensor) or type(tree) in _PLAIN:
        return
    if isinstance(tree, dict):
        for k, v in tree.items():
            if type(k) not in _PLAIN:
                raise TypeError(f"{where}: key {k!r} is a {type(k).__name__}")
            check_plain(v, f"{where}.{k}")
    elif type(tree) in (list, tuple):
        for i, v in enumerate(tree):
            check_plain(v, f"{where}[{i}]")
    else:
        raise TypeError(f"{where} is a {type(tree).__module__}.{type(tree).__qualname__}; "
                        "checkpoints hold only tensors and plain containers")


_DIGEST_TAG = b"egac-sha256:"
_COMMENT_LEN = len(_DIGEST_TAG) + 64
_EOCD = b"PK\x05\x06"  # zip's end-of-central-directory record, 22 bytes + the comment


def seal(data: bytes) -> bytes:
    """``torch.save`` output with its SHA-256 as the zip comment (see the module doc)."""
    if len(data) < 22 or data[-22:-18] != _EOCD or data[-2:] != b"\x00\x00":
        raise ValueError("seal: expected a zip archive without a comment (torch.save output)")
    comment = _DIGEST_TAG + hashlib.sha256(data[:-2]).hexdigest().encode()
    return data[:-2] + _COMMENT_LEN.to_bytes(2, "little") + comment


def unseal(data: bytes) -> bytes | None:
    """The archive without its digest comment if the digest matches; ``None`` if the file
    carries no digest. Raises ``ValueError`` if it carries one that does not match."""
    tail = len(data) - _COMMENT_LEN
    if tail < 24 or data[tail:tail + len(_DIGEST_TAG)] != _DIGEST_TAG:
        return None
    body = data[:tail - 2]
    if (data[tail - 2:tail] != _COMMENT_LEN.to_bytes(2, "little")
            or hashlib.sha256(body).hexdigest().encode() != data[tail + len(_DIGEST_TAG):]):
        raise ValueError("its bytes do not match the digest written with it")
    return body + b"\x00\x00"


def save_checkpoint(path: str | Path, meta: Mapping[str, Any], config: Mapping[str, Any],
                    state: Mapping[str, Any]) -> Path:
    """Write a checkpoint atomically (temp file, fsync, ``os.replace``); returns its path.

    Refuses (``TypeError``) state that ``torch.load(weights_only=True)`` could not read back.
    """
    path = Path(path)
    payload = {"format": FORMAT, "version": VERSION, "meta": dict(meta),
               "config": dict(config), "state": dict(state)}
    check_plain(payload)
    buf = io.BytesIO()
    torch.save(payload, buf)
    data = seal(buf.getvalue())
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with tmp.open("wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    # A process killed mid-write (kill -9) leaves its temporary file behind: nothing reads
    # it, so the next successful write clears away those of writers no longer alive.
    for stale in path.parent.glob(".step_*.pt.tmp-*"):
        if not _writer_alive(stale):
            stale.unlink(missing_ok=True)
    return path


def _writer_alive(tmp: Path) -> bool:
    """Whether the process that names ``tmp`` (``….tmp-<pid>``) still runs on this host."""
    pid = tmp.name.rsplit("-", 1)[-1]
    if not pid.isdigit():
        return True  # not ours to judge: keep it
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # alive, another user's
    return True


def checkpoint_step(path: str | Path) -> int:
    """The training step of a ``step_<n>.pt`` checkpoint (:func:`checkpoint_path`)."""
    m = _STEP_FILE.fullmatch(Path(path).name)
    if m is None:
        raise ValueError(f"{path}: not a checkpoint name (step_<n>.pt)")
    return int(m.group(1))


def latest_checkpoint(directory: str | Path) -> Path | None:
    """The highest-step ``step_*.pt`` in ``directory`` or ``directory/checkpoints``."""
    found = checkpoints_newest_first(directory)
    return found[0] if found else None


def checkpoints_newest_first(directory: str | Path) -> list[Path]:
    """The ``step_*.pt`` of ``directory`` or ``directory/checkpoints``, highest step first."""
    directory = Path(directory)
    for d in (directory / CHECKPOINT_DIR, directory):
        found = [(int(m.group(1)), p) for p in d.glob("step_*.pt")
                 if (m := _STEP_FILE.fullmatch(p.name))]
        if found:
            return [p for _, p in sorted(found, reverse=True)]
    return []


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file as given, or the latest one of a run directory."""
    path = Path(path).expanduser()
    if path.is_dir():
        found = latest_checkpoint(path)
        if found is None:
            raise CheckpointError(f"checkpoint {path}: directory holds no step_*.pt "
                                  f"(looked in it and in {CHECKPOINT_DIR}/)")
        return found
    if not path.exists():
        raise CheckpointError(f"checkpoint {path}: no such file or directory")
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and check a checkpoint (tensors land on the CPU).

    ``path`` is a checkpoint file, or a run directory: then its newest checkpoint that is
    intact, with a warning naming each newer one that is not. Raises
    :class:`CheckpointError` for a missing, truncated, damaged, foreign or unsafe file (or
    a directory without an intact one).
    """
    path = Path(path).expanduser()
    if not path.is_dir():
        return _load_file(resolve_checkpoint(path))
    candidates = checkpoints_newest_first(path)
    if not candidates:
        resolve_checkpoint(path)  # raises, saying where it looked
    damaged: list[str] = []
    for candidate in candidates:
        try:
            ckpt = _load_file(candidate)
        except CheckpointError as e:
            damaged.append(str(e))
            continue
        for why in damaged:
            log.warning("%s; skipping it", why)
        if damaged:
            log.warning("using %s, the newest intact checkpoint of %s", candidate, path)
        return ckpt
    raise CheckpointError(f"checkpoint {path}: none of its {len(candidates)} checkpoints is "
                          f"intact; the newest: {damaged[0]}")


def _load_file(path: Path) -> dict[str, Any]:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"checkpoint {path}: cannot be read ({e.strerror})") from None
    try:
        body = unseal(data)
    except ValueError as e:
        raise CheckpointError(f"checkpoint {path}: damaged ({e}); use an earlier "
                              "checkpoint") from None
    try:
        # What was verified is what is loaded: the bytes in memory, not the file again.
        ckpt = torch.load(io.BytesIO(data if body is None else body), map_location="cpu",
                          weights_only=True)
    except pickle.UnpicklingError as e:
        # The weights-only unpickler refuses classes and functions by name ("Unsupported
        # global"); anything else it cannot parse is a damaged or foreign file.
        if "unsupported global" in str(e).lower():
            raise CheckpointError(
                f"checkpoint {path}: holds objects other than tensors and plain containers; "
                "refusing to unpickle it (loaded with torch.load(weights_only=True))"
            ) from None
        raise CheckpointError(f"checkpoint {path}: file is truncated or not a torch "
                              "checkpoint (it does not unpickle)") from None
    except Exception as e:
        raise CheckpointError(f"checkpoint {path}: file is truncated or not a torch "
                              f"checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not an egac checkpoint (no "
                              f"format={FORMAT!r} marker)")
    version = ckpt.get("version")
    if version not in READABLE_VERSIONS:
        raise CheckpointError(f"checkpoint {path}: format version {version}, this egac reads "
                              f"versions {', '.join(map(str, READABLE_VERSIONS))}")
    for key in ("meta", "config", "state"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"checkpoint {path}: incomplete (no {key!r} section)")
    if body is None:
        if version != 1:
            raise CheckpointError(f"checkpoint {path}: damaged (the digest written with it "
                                  "is missing or garbled); use an earlier checkpoint")
        log.warning("checkpoint %s: format version 1 has no digest, so damage inside it "
                    "cannot be detected", path)
    ckpt["path"] = str(path)
    return ckpt


def check_compatible(ckpt: Mapping[str, Any], expected: Mapping[str, Any]) -> None:
    """Refuse a checkpoint whose ``meta`` differs from this run's in a key that matters.

    ``expected`` holds e.g. ``algo``, ``obs_dim``, ``act_dim``, ``num_envs``.
    """
    path, meta = ckpt["path"], ckpt["meta"]
    for key, want in expected.items():
        have = meta.get(key)
        if have == want:
            continue
        run_key = {"algo": "algo", "num_envs": "env.num_envs"}.get(key, key)
        raise CheckpointError(f"checkpoint {path} was written for {run_key}={have}, "
                              f"this run is {run_key}={want}")


def config_differences(old: Mapping[str, Any], new: Mapping[str, Any],
                       prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two plain config trees."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        dotted = f"{prefix}{key}"
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += config_differences(a, b, f"{dotted}.")
        elif a != b:
            out.append(dotted)
    return out
