"""The one config-check helper and the error it raises, shared by every config dataclass.

Every range check in egac (the trainer's, the simulator's, each learner's, the
evaluation's) goes through :func:`check`, so a bad value is always a
:class:`ConfigError` whose message starts with the dotted key it names.

:func:`check_finite` is the one finiteness check: every ``validate()`` starts with it, so a
NaN or infinity in any float key (lists of floats and nested configs included) is refused
by name before a range check can let it through (``inf > 0`` holds) and before anything
is built from it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from typing import Any


class ConfigError(ValueError):
    """A configuration value that cannot work; the message starts with the dotted key."""


def check(cond: bool, key: str, msg: str) -> None:
    """``ConfigError("algo.lr_actor: must be > 0, got -1")`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: {msg}")


def _is_float(x: object) -> bool:
    # bool is an int, and ints are finite; only floats can be NaN or infinite.
    return isinstance(x, float)


def _leaves(value: Any, key: str) -> Iterator[tuple[str, Any]]:
    """``(dotted key, value)`` of every field of a dataclass, at any depth (dicts of
    dataclasses included); a list is one leaf, named by its key."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            yield from _leaves(getattr(value, f.name), f"{key}.{f.name}" if key else f.name)
    elif isinstance(value, Mapping):
        for k, v in value.items():
            yield from _leaves(v, f"{key}.{k}" if key else str(k))
    else:
        yield key, value


def check_finite(cfg: Any, prefix: str = "") -> None:
    """Raise ``ConfigError("<prefix>.<key>: must be finite, got inf")`` for the first float
    field of the dataclass ``cfg`` (at any depth, entries of lists included) that is NaN or
    infinite."""
    for key, value in _leaves(cfg, prefix):
        if _is_float(value):
            check(math.isfinite(value), key, f"must be finite, got {value}")
        elif isinstance(value, list | tuple):
            check(all(math.isfinite(v) for v in value if _is_float(v)), key,
                  f"must be finite numbers, got {list(value)}")
