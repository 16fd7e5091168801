"""Checkpoints: what a run needs to continue, written atomically, read without unpickling code.

A checkpoint is one ``torch.save`` file of tensors and plain containers only (dicts, lists,
tuples, numbers, strings), so it loads with ``torch.load(weights_only=True)``: opening a
checkpoint from elsewhere cannot run code. Its top level::

    {"format": "egac-checkpoint", "version": 1,
     "meta":   {"algo", "obs_dim", "act_dim", "num_envs", "global_step", ...},
     "config": the run's composed config as plain containers,
     "state":  {"trainer", "learner", "env", "buffer" (or None), "logger", "rng"}}

What goes into ``state`` is declared in one place, :meth:`egac.trainer.Trainer.state_dict`.

Writes go to a temporary file in the same directory, are fsynced and then renamed over
the target (``os.replace``), so a crash mid-write never leaves a half-written checkpoint
under a checkpoint's name: the last good one stays readable.
"""

from __future__ import annotations

import os
import pickle
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

FORMAT = "egac-checkpoint"
VERSION = 1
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


def save_checkpoint(path: str | Path, meta: Mapping[str, Any], config: Mapping[str, Any],
                    state: Mapping[str, Any]) -> Path:
    """Write a checkpoint atomically (temp file, fsync, ``os.replace``); returns its path.

    Refuses (``TypeError``) state that ``torch.load(weights_only=True)`` could not read back.
    """
    path = Path(path)
    payload = {"format": FORMAT, "version": VERSION, "meta": dict(meta),
               "config": dict(config), "state": dict(state)}
    check_plain(payload)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with tmp.open("wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def latest_checkpoint(directory: str | Path) -> Path | None:
    """The highest-step ``step_*.pt`` in ``directory`` or ``directory/checkpoints``."""
    directory = Path(directory)
    for d in (directory / CHECKPOINT_DIR, directory):
        found = [(int(m.group(1)), p) for p in d.glob("step_*.pt")
                 if (m := _STEP_FILE.fullmatch(p.name))]
        if found:
            return max(found)[1]
    return None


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
    """Read and check the envelope of a checkpoint (tensors land on the CPU).

    Raises :class:`CheckpointError` for a missing, truncated, foreign or unsafe file.
    """
    path = resolve_checkpoint(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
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
    if version != VERSION:
        raise CheckpointError(f"checkpoint {path}: format version {version}, this egac reads "
                              f"version {VERSION}")
    for key in ("meta", "config", "state"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"checkpoint {path}: incomplete (no {key!r} section)")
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
