"""Populations as cluster jobs: ``hydra/launcher=population_slurm`` (and
``population_submitit_local``, the same code path on this machine) and
``hydra/launcher=population_ray``.

With ``hydra.launcher.backend=submitit`` the population launcher plans a sweep as it always
does (:func:`egac.population.sweep.plan`: one population per group of jobs that can share a
computation, at most ``max_members`` each, split to fit ``memory_budget_gb``), then submits
every unit as one submitit job — a SLURM job (``cluster: slurm``) or a process on this
machine (``cluster: local``) — instead of training it here. A population's job trains it
with :func:`egac.population.sweep.train_unit`, as a worker process of ``processes`` > 1
would; a solo unit's job runs Hydra's ``run_job``, as Hydra's submitit launcher does. So a
sweep of 16 settings × 10 seeds is a handful of cluster jobs, each one population (on a GPU
node, K in the hundreds), and its run dirs are what a local population sweep writes.

With ``hydra.launcher.backend=ray`` every unit is one Ray task instead (:func:`run_units_ray`:
a local Ray cluster, or the one at ``ray.init.address``), with the resources of
``ray.remote``.

The launcher waits for every job. A job that dies (killed, out of time, out of memory)
fails its members' jobs with submitit's reason and the path of its log; the other jobs go
on. Re-running the sweep into the same ``hydra.sweep.dir`` resumes every member that left
checkpoints, as with the local backend (the plan is made again, in the launcher's process,
before anything is submitted), and each population's job prepares its members again on its
node, so that a job the cluster starts again resumes them too (:func:`population_job`).
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import logging
import os
import re
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, run_job, setup_globals
from hydra.types import HydraContext, TaskFunction

from egac.checks import ConfigError
from egac.config import resolve_threads

log = logging.getLogger("egac.population")

CLUSTERS = ("local", "slurm", "debug")
"""submitit's executors: ``debug`` runs the jobs one after another in the launcher's own
process (submitit's DebugExecutor), for stepping through with a debugger."""


EXTRAS = {"submitit": ("submitit", "launchers"), "ray": ("ray", "ray")}
"""Each cluster backend's module, and the egac extra that installs it."""


def require(backend: str) -> None:
    """Refuse ``backend`` where its package is not installed, naming the install."""
    module, extra = EXTRAS[backend]
    try:
        importlib.import_module(module)
    except ImportError:
        raise ConfigError(f"hydra.launcher.backend: {backend} needs the {module} package, "
                          f"which is not installed: pip install -e '.[{extra}]'") from None


def check_submitit(options: dict[str, Any]) -> None:
    """Refuse a ``hydra.launcher.submitit`` block that cannot work, by its key."""
    cluster = options.get("cluster")
    if cluster not in CLUSTERS:
        raise ConfigError(f"hydra.launcher.submitit.cluster: must be one of "
                          f"{', '.join(CLUSTERS)}, got {cluster!r}")
    for key in ("nodes", "tasks_per_node"):
        if options.get(key) not in (None, 1):
            raise ConfigError(
                f"hydra.launcher.submitit.{key}: must be 1, got {options[key]}: a population "
                "trains in one process, and every further task would train it again into "
                "the same run dirs (give it more cores with cpus_per_task)")
    if not options.get("folder"):
        raise ConfigError("hydra.launcher.submitit.folder: where submitit keeps each job's "
                          "pickles and logs (e.g. ${hydra.sweep.dir}/.submitit/%j); got "
                          f"{options.get('folder')!r}")


def executor(options: dict[str, Any]) -> Any:
    """A submitit executor for ``options`` (``cluster``, ``folder``, and any parameter of
    ``submitit.AutoExecutor.update_parameters``: ``timeout_min``, ``cpus_per_task``,
    ``gpus_per_node``, ``mem_gb``, ``slurm_partition``, ``slurm_account`` …; null values
    are left out)."""
    import submitit

    check_submitit(options)
    params = {k: v for k, v in options.items() if k not in ("cluster", "folder")
              and v is not None}
    try:
        ex = submitit.AutoExecutor(folder=str(options["folder"]), cluster=options["cluster"])
    except RuntimeError as e:  # cluster=slurm where there is no SLURM
        raise ConfigError(
            f"hydra.launcher.submitit.cluster: {options['cluster']}: {e} (on a machine "
            "without it, hydra/launcher=population_submitit_local runs the same jobs here)"
            ) from None
    try:
        ex.update_parameters(**params)
    except (ValueError, NameError) as e:  # submitit names the parameter it does not know
        raise ConfigError(f"hydra.launcher.submitit: {e}") from None
    return ex


def check_executor(options: dict[str, Any]) -> None:
    """:func:`executor` for ``options`` in a scratch folder: its error (a cluster that is
    not there, a parameter submitit does not know) before the launcher does anything."""
    check_submitit(options)
    with tempfile.TemporaryDirectory() as scratch:
        executor({**options, "folder": str(Path(scratch, "%j"))})


def node_threads(threads: int) -> int:
    """A population job's torch threads on its node: ``threads``, or for 0 SLURM's
    ``$SLURM_CPUS_PER_TASK`` where set, else :func:`egac.config.resolve_threads` (
    ``$OMP_NUM_THREADS``, else the cores this process may use). (Ray tasks are given their
    ``num_cpus``: :func:`run_units_ray`.)"""
    if threads:
        return threads
    slurm = os.environ.get("SLURM_CPUS_PER_TASK", "")
    return int(slurm) if slurm.isdigit() and int(slurm) > 0 else resolve_threads(0)


def population_job(jobs: list[Any], impl: str, threads: int) -> list[JobReturn]:
    """A submitted population: :func:`egac.population.sweep.train_unit` on this node, with
    :func:`node_threads` torch threads. Each member is prepared again here first
    (:func:`egac.population.sweep.prepare`), so that a job SLURM or submitit starts again
    (requeued after a preemption or a node failure) resumes its members from the
    checkpoints its first run left instead of starting over them; a member that cannot
    start fails alone."""
    from egac.population.sweep import Unit, _console_logging, prepare, train_unit

    _console_logging(jobs[0].config)
    for job in jobs:
        job.error = None
        prepare(job)
    ok = [job for job in jobs if job.error is None]
    trained = iter(train_unit(Unit(ok), impl, node_threads(threads)) if ok else [])
    return [next(trained) if job.error is None else _failed(job, job.error) for job in jobs]


def solo_job(hydra_context: HydraContext, task_function: TaskFunction, config: Any,
             singleton_state: dict[Any, Any]) -> JobReturn:
    """A submitted solo job: Hydra's ``run_job`` in the launcher's Hydra state, as Hydra's
    own submitit launcher runs a job (its torch threads are the run's own ``threads``)."""
    Singleton.set_state(singleton_state)
    setup_globals()
    return run_job(hydra_context=hydra_context, task_function=task_function, config=config,
                   job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir")


def absolute_sweep_dirs(units: Sequence[Any]) -> None:
    """Every job's ``hydra.sweep.dir`` made absolute, as the launcher's machine resolves it,
    so that a job writes there (a solo job's run dir, a member's set-aside partial run)
    from a node whose working directory is elsewhere (a remote Ray worker's)."""
    from omegaconf import open_dict, read_write

    for unit in units:
        for job in unit.jobs:
            cfg = copy.deepcopy(job.config)
            with read_write(cfg.hydra.sweep), open_dict(cfg.hydra.sweep):
                cfg.hydra.sweep.dir = str(Path(str(cfg.hydra.sweep.dir)).absolute())
            job.config = cfg


def _failed(job: Any, err: BaseException) -> JobReturn:
    from egac.population.sweep import _job_return

    return _job_return(job, err, failed=True)


def unit_label(unit: Any) -> str:
    """``jobs 0, 1 as one population`` or ``job 2 solo (<why>)``, for the launcher's log."""
    ids = ", ".join(str(j.idx) for j in unit.jobs)
    if unit.solo_reason is None:
        return f"jobs {ids} as one population"
    return f"job {ids} solo ({unit.solo_reason})"


def gather(submitted: Sequence[tuple[Any, Any]], wait: Callable[[Any], Any],
           errors: type[BaseException] | tuple[type[BaseException], ...],
           failure: Callable[[Any, BaseException], str]) -> dict[int, JobReturn]:
    """Wait for every submitted ``(unit, handle)`` (``wait(handle)``: a population's list
    of job returns, a solo job's one) and give each job's return by its index in the sweep;
    a handle whose wait raises one of ``errors`` (the job died) fails its unit's jobs with
    ``failure(handle, error)``, and the others go on."""
    returns: dict[int, JobReturn] = {}
    for unit, handle in submitted:
        try:
            result = wait(handle)
            rets = result if unit.solo_reason is None else [result]
        except errors as e:
            err = RuntimeError(failure(handle, e))
            log.error("jobs %s: %s", ", ".join(str(j.idx) for j in unit.jobs), err)
            rets = [_failed(job, err) for job in unit.jobs]
        for job, ret in zip(unit.jobs, rets, strict=True):
            returns[job.idx] = ret
    return returns


def why_failed(e: BaseException) -> str:
    """One line for a submitted job's failure: the exception that ended it, or that its
    process died without a result."""
    from submitit.core.utils import FailedJobError, UncompletedJobError

    text = str(e)
    if isinstance(e, FailedJobError):  # (a subclass of UncompletedJobError)
        # "... failed during processing with trace:\n----...\n<trace>\n----...\n<paths>"
        parts = [p for p in re.split(r"\n-{10,}\n", text) if p.strip()]
        trace = parts[1] if len(parts) > 1 else text
        lines = [x.strip() for x in trace.splitlines() if x.strip()]
        return lines[-1] if lines else type(e).__name__  # the exception, the trace's last
    if isinstance(e, UncompletedJobError):
        return ("its process ended without a result (killed, out of memory, or past "
                "hydra.launcher.submitit.timeout_min)")
    lines = [x.strip() for x in text.splitlines() if x.strip()]
    return lines[0] if lines else type(e).__name__


def run_units(ex: Any, units: Sequence[Any], options: dict[str, Any],
              hydra_context: HydraContext, task_function: TaskFunction, impl: str,
              threads: int) -> dict[int, JobReturn]:
    """Submit every unit as one job of the submitit executor ``ex`` (:func:`executor` of
    ``options``) and wait for all; each job's returns by its index in the sweep (module
    doc)."""
    submitted: list[tuple[Any, Any]] = []
    try:
        return _submit_and_wait(ex, units, options, hydra_context, task_function, impl,
                                threads, submitted)
    except BaseException:  # interrupted (Ctrl-C): no job goes on writing into the sweep
        for _, sj in submitted:
            with contextlib.suppress(Exception):
                sj.cancel(check=False)
        raise
    finally:
        unused = Path(str(options["folder"]))  # the folder named with %j itself stays empty
        if "%j" in unused.name and unused.is_dir() and not any(unused.iterdir()):
            unused.rmdir()


def _submit_and_wait(ex: Any, units: Sequence[Any], options: dict[str, Any],
                     hydra_context: HydraContext, task_function: TaskFunction, impl: str,
                     threads: int, submitted: list[tuple[Any, Any]]
                     ) -> dict[int, JobReturn]:
    state = Singleton.get_state()
    absolute_sweep_dirs(units)
    # On SLURM one job array for the whole sweep.
    with ex.batch() if options["cluster"] == "slurm" else contextlib.nullcontext():
        for unit in units:
            if unit.solo_reason is None:
                sj = ex.submit(population_job, unit.jobs, impl, threads)
            else:
                sj = ex.submit(solo_job, hydra_context, task_function, unit.jobs[0].config,
                               state)
            submitted.append((unit, sj))
    for n, (unit, sj) in enumerate(submitted):  # job ids exist once the array is submitted
        log.info("unit %d/%d: %s: submitit %s job %s, log %s", n + 1, len(units),
                 unit_label(unit), options["cluster"], sj.job_id, sj.paths.stderr)
    return gather(submitted, lambda sj: sj.result(), Exception,
                  lambda sj, e: f"submitit job {sj.job_id} failed: {why_failed(e)}; its log: "
                                f"{sj.paths.stderr}")


# ---------------------------------------------------------------------------------- Ray
def check_ray(options: dict[str, Any]) -> None:
    """Refuse a ``hydra.launcher.ray`` block that cannot work, by its key."""
    for key in options:
        if key not in ("init", "remote"):
            raise ConfigError(f"hydra.launcher.ray.{key}: unknown; the block has init (for "
                              "ray.init) and remote (for ray.remote)")
    init = options.get("init") or {}
    if init.get("address") is not None:
        for key in ("num_cpus", "num_gpus", "resources", "object_store_memory"):
            if init.get(key) is not None:
                raise ConfigError(
                    f"hydra.launcher.ray.init.{key}: must be null with init.address "
                    f"({init['address']}): an existing cluster has its own")
    remote = options.get("remote") or {}
    if remote.get("max_retries", 0) != 0:
        raise ConfigError(
            f"hydra.launcher.ray.remote.max_retries: must be 0, got {remote['max_retries']}: "
            "a retried population would start again over its members' run dirs; re-run the "
            "sweep instead, which resumes them from their checkpoints")


def _ray_solo_job(hydra_context: HydraContext, task_function: TaskFunction, config: Any,
                  singleton_state: dict[Any, Any]) -> JobReturn:
    """:func:`solo_job` with Hydra's config set, as Hydra's Ray launcher runs a job."""
    from hydra.core.hydra_config import HydraConfig

    setup_globals()
    Singleton.set_state(singleton_state)
    HydraConfig.instance().set_config(config)
    return solo_job(hydra_context, task_function, config, singleton_state)


def _ray_failure(ref: Any, e: BaseException) -> str:
    lines = [x.strip() for x in str(e).splitlines() if x.strip()]
    return (f"Ray task {ref.task_id().hex()} failed: {type(e).__name__}: "
            f"{lines[-1] if lines else ''}")


def run_units_ray(units: Sequence[Any], options: dict[str, Any],
                  hydra_context: HydraContext, task_function: TaskFunction, impl: str,
                  threads: int) -> dict[int, JobReturn]:
    """Every unit as one Ray task (a population: :func:`population_job`; a solo job:
    Hydra's ``run_job``), on the cluster ``ray.init(**options["init"])`` joins or starts
    (shut down at the end if this call started it), each task with
    ``ray.remote(**options["remote"])``'s resources (``max_retries`` 0: :func:`check_ray`);
    waits for all; each job's returns by its index in the sweep."""
    import ray

    check_ray(options)
    init = {k: v for k, v in (options.get("init") or {}).items() if v is not None}
    if "address" not in init:
        # A new local cluster ("local": not one found through $RAY_ADDRESS or `ray start`),
        # with a small object store as Hydra's Ray launcher gives it, enough for job returns.
        init["address"] = "local"
        init.setdefault("object_store_memory", 78643200)
    remote = {"max_retries": 0, **(options.get("remote") or {})}
    # Each task's torch threads: its CPUs (Ray sets $OMP_NUM_THREADS only where unset).
    threads = threads or max(1, int(remote.get("num_cpus") or 1))
    started = not ray.is_initialized()
    if started:
        ray.init(**init)
    refs: list[tuple[Any, Any]] = []
    try:
        absolute_sweep_dirs(units)
        pop = ray.remote(**remote)(population_job)
        solo = ray.remote(**remote)(_ray_solo_job)
        state = Singleton.get_state()
        for n, unit in enumerate(units):
            if unit.solo_reason is None:
                ref = pop.remote(unit.jobs, impl, threads)
            else:
                ref = solo.remote(hydra_context, task_function, unit.jobs[0].config, state)
            refs.append((unit, ref))
            log.info("unit %d/%d: %s: Ray task %s", n + 1, len(units), unit_label(unit),
                     ref.task_id().hex())
        return gather(refs, ray.get, ray.exceptions.RayError, _ray_failure)
    except BaseException:  # interrupted: no task goes on writing into the sweep
        for _, ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
