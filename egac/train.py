"""Hydra entry point: ``python -m egac.train +algo=<name> [key=value ...]``.

The config is composed from ``conf/`` (the package ``egac.conf``, found from any working
directory and from a wheel), validated against the schema in :mod:`egac.config`, and the
run writes into Hydra's run directory: TensorBoard events, ``episodes.csv`` and
``checkpoints/`` (see :mod:`egac.logger`, :mod:`egac.checkpoint`). Sweeps use Hydra's
multirun (``-m``), with one sub-directory per run named from its overrides.

A run that cannot start (no ``+algo=``, a bad value, an unusable checkpoint, a run
directory it cannot write) or that diverges stops with a one-line message naming the cause;
inside a sweep the error is raised instead, so Hydra marks that job failed and the others go
on. A run that cannot start leaves an existing run directory as it was: its ``.hydra/``
record is written only once the run is accepted (:func:`write_record`).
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
from hydra.experimental.callback import Callback as HydraCallback
from hydra.types import RunMode
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

from egac.checkpoint import CheckpointError
from egac.config import ConfigError, composition_error, resolve_threads, validate
from egac.trainer import (
    Callback,
    NonFiniteError,
    RunDirError,
    Trainer,
    TrainResult,
    check_writable,
)

log = logging.getLogger("egac.train")


RECORD_DIR = ".hydra"
"""Where a run's composed config, Hydra config and overrides are recorded."""
_REFUSALS = (ConfigError, CheckpointError, FileExistsError, RunDirError)


def start(cfg: DictConfig, run_dir: str | Path, callbacks: Sequence[Callback] = ()
          ) -> Trainer:
    """Validate ``cfg``, set torch's thread count and build the :class:`Trainer` for
    ``run_dir``: every check that can refuse a run runs here, before any training."""
    typed = validate(cfg)
    torch.set_num_threads(resolve_threads(typed.threads))
    trainer = Trainer(typed, run_dir, callbacks)
    log.info("run dir %s | algo=%s guide=%s device=%s threads=%d num_envs=%d", run_dir,
             typed.algo.name, getattr(typed.algo, "guide", "none"), trainer.device,
             torch.get_num_threads(), typed.env.num_envs)
    return trainer


def finish(trainer: Trainer) -> TrainResult:
    """Train to the end and log what the run left."""
    result = trainer.train()
    log.info("%s: %d steps, %d episodes, %d updates; checkpoint %s",
             "stopped by a callback" if result.stopped_early else "done", result.global_step,
             result.episodes, result.updates, result.last_checkpoint)
    return result


def run(cfg: DictConfig, run_dir: str | Path, callbacks: Sequence[Callback] = ()
        ) -> TrainResult:
    """Validate ``cfg``, set torch's thread count, train into ``run_dir`` (``callbacks``:
    see :class:`egac.trainer.Callback`)."""
    return finish(start(cfg, run_dir, callbacks))


def write_record(run_dir: str | Path, cfg: DictConfig) -> None:
    """``.hydra/{config,hydra,overrides}.yaml``, the files Hydra itself would write.

    conf/config.yaml turns Hydra's own writing off (``hydra.output_subdir: null``): Hydra
    writes them before the task starts, so a refused run (a resume with a changed
    ``env.num_envs``, say) would overwrite the record of the run already in ``run_dir``.
    Written here once :func:`start` has accepted the run, they always describe the run
    whose results lie beside them.
    """
    out = Path(run_dir) / RECORD_DIR
    out.mkdir(parents=True, exist_ok=True)
    hydra_cfg = HydraConfig.instance().cfg
    for name, node in (("config.yaml", cfg), ("hydra.yaml", hydra_cfg),
                       ("overrides.yaml", hydra_cfg.hydra.overrides.task)):
        (out / name).write_text(OmegaConf.to_yaml(node), encoding="utf-8")


class RunDirCheck(HydraCallback):
    """Hydra callback (conf/config.yaml): refuses an unwritable ``hydra.run.dir`` in one
    line before Hydra itself writes there (its log file), which would fail with a traceback.
    """

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        run_dir = Path(to_absolute_path(str(config.hydra.run.dir)))
        try:
            check_writable(run_dir, files=("episodes.csv", f"{config.hydra.job.name}.log"))
        except RunDirError as e:
            # Hydra has not set up logging yet: the message goes to stderr as it is.
            print(f"[egac.train][ERROR] - {e}", file=sys.stderr)
            sys.exit(1)


@hydra.main(config_path="pkg://egac.conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    """Returns the final ``rollout/ep_rew_mean``, for optimising sweepers."""
    hc = HydraConfig.get()
    run_dir = hc.runtime.output_dir
    try:
        trainer = start(cfg, run_dir)
    except _REFUSALS as e:
        if hc.mode == RunMode.MULTIRUN:
            raise
        # A refused run leaves the directory as it found it: its log file too.
        for handler in logging.getLogger().handlers:
            if isinstance(handler, logging.FileHandler):
                logging.getLogger().removeHandler(handler)
                handler.close()
        log.error("%s", e)
        sys.exit(2 if isinstance(e, ConfigError) else 1)
    write_record(run_dir, cfg)
    try:
        result = finish(trainer)
    except NonFiniteError as e:
        if hc.mode == RunMode.MULTIRUN:
            raise
        log.error("%s", e)
        sys.exit(1)
    return result.stats.get("rollout/ep_rew_mean")


def cli() -> None:
    """``python -m egac.train``: :func:`main`, with Hydra's own errors about the command
    line as one line naming the key, exit status 2, and a multirun job's refusal or
    divergence as the one line a solo run prints (:func:`one_line_hydra_errors`)."""
    one_line_hydra_errors(main, (*_REFUSALS, NonFiniteError))


def one_line_hydra_errors(hydra_main: Callable[[], Any],
                          job_errors: tuple[type[BaseException], ...] = ()) -> None:
    """Call a ``@hydra.main`` function with Hydra's own errors about the command line (a
    wrong type, an unknown key, a missing group option, a bad override) as one line naming
    the key on stderr and exit status 2, like egac's own checks, before any run dir exists.
    ``HYDRA_FULL_ERROR=1`` still gives Hydra's full report.

    Hydra composes the config, and reports what fails, before the function body runs:
    inside ``run_and_report`` of ``hydra._internal.utils`` (Hydra 1.3), which prints several
    lines and exits 1. That function is swapped, for this call only, for one that turns the
    composition errors into the one line and leaves everything else to Hydra's report.

    ``job_errors``: exceptions that a multirun's job raised, which Hydra's sweeper raises
    again once the jobs have run (after logging "Error executing job with overrides: …"),
    printed as their one line too — a :class:`~egac.checks.ConfigError` with exit status 2,
    the others 1 — instead of a traceback through Hydra's internals. The other jobs'
    results are already written by then.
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
            except job_errors as e:
                if os.environ.get("HYDRA_FULL_ERROR") == "1":
                    raise
                print(f"{e} (a job of this multirun; the log above names its overrides)",
                      file=sys.stderr)
                sys.exit(2 if isinstance(e, ConfigError) else 1)

        return report(composing)

    hydra_utils.run_and_report = one_line_composition_errors
    try:
        hydra_main()
    finally:
        hydra_utils.run_and_report = report


if __name__ == "__main__":
    # Call the function through the module `egac.train`, not `__main__`, so that launchers
    # that pickle it (joblib, submitit) refer to it by an importable name.
    from egac.train import cli as _cli

    _cli()
