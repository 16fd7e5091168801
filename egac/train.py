"""Hydra entry point: ``python -m egac.train +algo=<name> [key=value ...]``.

The config is composed from ``conf/`` (the package ``egac.conf``, found from any working
directory and from a wheel), validated against the schema in :mod:`egac.config`, and the
run writes into Hydra's run directory: TensorBoard events, ``episodes.csv`` and
``checkpoints/`` (see :mod:`egac.logger`, :mod:`egac.checkpoint`). Sweeps use Hydra's
multirun (``-m``), with one sub-directory per run named from its overrides.

A run that cannot start (no ``+algo=``, a bad value, an unusable checkpoint) or that
diverges stops with a one-line message naming the cause; inside a sweep the error is raised
instead, so Hydra marks that job failed and the others go on.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from egac.checkpoint import CheckpointError
from egac.config import ConfigError, resolve_threads, validate
from egac.trainer import Callback, NonFiniteError, Trainer, TrainResult

log = logging.getLogger("egac.train")


def run(cfg: DictConfig, run_dir: str | Path, callbacks: Sequence[Callback] = ()
        ) -> TrainResult:
    """Validate ``cfg``, set torch's thread count, train into ``run_dir`` (``callbacks``:
    see :class:`egac.trainer.Callback`)."""
    typed = validate(cfg)
    torch.set_num_threads(resolve_threads(typed.threads))
    trainer = Trainer(typed, run_dir, callbacks)
    log.info("run dir %s | algo=%s device=%s threads=%d num_envs=%d", run_dir,
             typed.algo.name, trainer.device, torch.get_num_threads(), typed.env.num_envs)
    result = trainer.train()
    log.info("%s: %d steps, %d episodes, %d updates; checkpoint %s",
             "stopped by a callback" if result.stopped_early else "done", result.global_step,
             result.episodes, result.updates, result.last_checkpoint)
    return result


@hydra.main(config_path="pkg://egac.conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    """Returns the final ``rollout/ep_rew_mean``, for optimising sweepers."""
    hc = HydraConfig.get()
    try:
        result = run(cfg, hc.runtime.output_dir)
    except (ConfigError, CheckpointError, NonFiniteError, FileExistsError) as e:
        if hc.mode == RunMode.MULTIRUN:
            raise
        log.error("%s", e)
        sys.exit(2 if isinstance(e, ConfigError) else 1)
    return result.stats.get("rollout/ep_rew_mean")


if __name__ == "__main__":
    # Call the function through the module `egac.train`, not `__main__`, so that launchers
    # that pickle it (joblib, submitit) refer to it by an importable name.
    from egac.train import main as _main

    _main()
