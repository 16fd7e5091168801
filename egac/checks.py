"""The one config-check helper and the error it raises, shared by every config dataclass.

Every range check in egac (the trainer's, the simulator's, each learner's, the
evaluation's) goes through :func:`check`, so a bad value is always a
:class:`ConfigError` whose message starts with the dotted key it names.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value that cannot work; the message starts with the dotted key."""


def check(cond: bool, key: str, msg: str) -> None:
    """``ConfigError("algo.lr_actor: must be > 0, got -1")`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: {msg}")
