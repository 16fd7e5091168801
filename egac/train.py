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
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import hydra
import hydra._internal.utils as hydra_utils
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import ConfigCompositionException, OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig

from egac.checkpoint import CheckpointError
from egac.config import ConfigError, composition_error, resolve_threads, validate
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


def cli() -> None:
    """``python -m egac.train``: :func:`main`, with Hydra's own errors about the command
    line (a wrong type, an unknown key, a missing ``+algo`` option, a bad override) as one
    line naming the key on stderr and exit status 2, like egac's own checks, before any run
    dir exists. ``HYDRA_FULL_ERROR=1`` still gives Hydra's full report.

    Hydra composes the config, and reports what fails, before :func:`main` runs: inside
    ``run_and_report`` of ``hydra._internal.utils`` (Hydra 1.3), which prints several lines
    and exits 1. That function is swapped, for this call only, for one that turns the
    composition errors into the one line and leaves everything else to Hydra's report.
    """
    report = hydra_utils.run_and_report

    def one_line_composition_errors(func: Callable[[], Any]) -> Any:
        def composing() -> Any:
            try:
                return func()
            except (ConfigCompositionException, OverrideParseException) as e:
                if os.environ.get("HYDRA_FULL_ERROR") == "1":
                    raise
                print(composition_error(e), file=sys.stderr)
                # SystemExit passes through run_and_report, which catches Exception.
                sys.exit(2)

        return report(composing)

    hydra_utils.run_and_report = one_line_composition_errors
    try:
        main()
    finally:
        hydra_utils.run_and_report = report


if __name__ == "__main__":
    # Call the function through the module `egac.train`, not `__main__`, so that launchers
    # that pickle it (joblib, submitit) refer to it by an importable name.
    from egac.train import cli as _cli

    _cli()
