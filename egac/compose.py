"""Compose a config from a list of overrides, as ``python -m egac.train`` would.

Tests, benchmark scripts and notebooks need the very config the command line composes
(``conf/`` is the package ``egac.conf``), without running the Hydra app::

    cfg = compose_config(["+algo=ddpg", "seed=3", "train.total_steps=5000"])
    Trainer(cfg, run_dir).train()

Hydra keeps its state in a process-wide singleton (``GlobalHydra``) that may already be
initialised when these are called: inside a ``@hydra.main`` app, a notebook that called
``hydra.initialize`` or another test's fixture. :func:`compose` sets the caller's state
aside, composes from ``egac.conf`` and puts it back, so it can be called from anywhere,
any number of times.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

from hydra import compose as hydra_compose
from hydra import initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig

from egac.config import Config, validate

CONFIG_MODULE = "egac.conf"
VERSION_BASE = "1.3"
"""The Hydra version base of ``egac.train``'s ``@hydra.main``: the same defaults."""
SCHEMA_MODULES = {"config": "egac.config", "evaluate": "egac.evaluate"}
"""The module whose import registers each top-level config's schema in Hydra's store."""


def compose(overrides: Sequence[str] = (), config_name: str = "config", *,
            return_hydra_config: bool = False) -> DictConfig:
    """The config ``config_name`` (``config`` for training, ``evaluate`` for
    ``python -m egac.evaluate``) of ``conf/`` with ``overrides`` applied, unvalidated.

    ``return_hydra_config=True`` keeps the ``hydra`` node (e.g. its
    ``job.config.override_dirname`` settings). Composition errors are Hydra's own
    (``ConfigCompositionException``, naming the override).
    """
    if config_name in SCHEMA_MODULES:
        importlib.import_module(SCHEMA_MODULES[config_name])
    gh = GlobalHydra.instance()
    outer = gh.hydra if gh.is_initialized() else None
    # Hydra refuses to initialise twice; the caller's state is restored below.
    gh.clear()
    try:
        with initialize_config_module(CONFIG_MODULE, version_base=VERSION_BASE):
            return hydra_compose(config_name, overrides=list(overrides),
                                 return_hydra_config=return_hydra_config)
    finally:
        # initialize_config_module restored its own (empty) backup on exit.
        if outer is not None:
            GlobalHydra.instance().hydra = outer


def compose_config(overrides: Sequence[str] = ()) -> Config:
    """The validated training config for ``overrides`` (:func:`egac.config.validate`):
    what ``python -m egac.train <overrides>`` trains. Raises ``ConfigError`` naming the
    key of a bad value."""
    return validate(compose(overrides))
