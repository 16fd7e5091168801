"""A Hydra sweep as populations: the core of ``hydra/launcher=population``.

The launcher (``hydra_plugins/egac_population_launcher``) hands every job of a multirun to
:func:`launch`, which

1. composes each job's config as Hydra's own launchers do (``load_sweep_config``) and
   prepares its run dir as :func:`hydra.core.utils.run_job` and :func:`egac.train.start`
   would: validated config, writable dir, ``.hydra/`` record; a job that cannot start is
   reported failed with the solo run's message and the others go on;
2. groups the jobs that can share one computation (:func:`group_key`: equal configs but for
   :data:`egac.population.trainer.MEMBER_KEYS`) into populations of at most
   ``max_members`` members, split further to fit ``memory_budget_gb``
   (:func:`member_bytes`);
3. trains each population (:func:`egac.population.train_population`): one after another in
   this process, or, with ``processes`` > 1, side by side in that many worker processes
   (:func:`fill` first splits the populations until each worker has one); a group of one
   job, and a job whose learner or settings a population does not train
   (:func:`why_solo`), runs as a solo job (:func:`hydra.core.utils.run_job`) in this
   process. With ``backend`` ``submitit`` or ``ray`` every unit, population or solo job,
   is one cluster job instead (:mod:`egac.population.submit`: SLURM, submitit's local
   executor, Ray).

Every member writes its own run dir exactly as a solo job of the sweep would, so
``egac.analysis.load``, TensorBoard and ``egac.evaluate`` read a population sweep as they
read a joblib one. Re-running a sweep into the same ``hydra.sweep.dir`` resumes every
member that has checkpoints there (``resume=`` its own run dir).
"""

from __future__ import annotations

import copy
import itertools
import json
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobStatus, configure_log, filter_overrides, run_job
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from egac import provenance
from egac.checkpoint import CheckpointError, checkpoints_newest_first
from egac.checks import ConfigError
from egac.config import Config, resolve_threads, to_primitive, validate
from egac.population import submit
from egac.population.learner import POPULATION_ALGOS
from egac.population.trainer import MEMBER_KEYS, train_population
from egac.sim.obs import OBS_DIM
from egac.train import write_record
from egac.trainer import RunDirError, check_writable

log = logging.getLogger("egac.population")

NOT_GROUPING = (*MEMBER_KEYS, "resume", "threads", "train.progress_bar")
"""Keys in which two jobs of one population may differ: the members' own scalars, and keys
that do not change what is computed."""


@dataclass
class Job:
    """One job of the sweep: its composed config with Hydra's node (``config``), the task's
    config without it (``task_cfg``), and where it writes."""

    idx: int
    overrides: list[str]
    config: DictConfig
    task_cfg: DictConfig
    run_dir: Path
    typed: Config | None = None
    hydra_cfg: DictConfig | None = None
    error: BaseException | None = None
    """Why the job cannot start; it is then reported failed and never trained."""


@dataclass
class Unit:
    """What :func:`launch` trains in one go: a population of ``jobs``, or one solo job."""

    jobs: list[Job]
    solo_reason: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def _drop(tree: dict[str, Any], dotted: str) -> None:
    *parents, last = dotted.split(".")
    for part in parents:
        tree = tree.get(part)
        if not isinstance(tree, dict):
            return
    tree.pop(last, None)


def group_key(tree: dict[str, Any]) -> str:
    """Two jobs may train in one population iff their keys are equal: the config without
    :data:`NOT_GROUPING` (algorithm, network widths, batch and buffer size, env, total
    steps, device ...)."""
    tree = copy.deepcopy(tree)
    for key in NOT_GROUPING:
        _drop(tree, key)
    return json.dumps(tree, sort_keys=True, default=str)


def why_solo(cfg: Config) -> str | None:
    """Why a job cannot be a population member, or None if it can."""
    if cfg.algo.name not in POPULATION_ALGOS:
        return (f"algo {cfg.algo.name!r}: populations train "
                f"{', '.join(POPULATION_ALGOS)} so far")
    if cfg.env.kind != "ara":
        return (f"env.kind={cfg.env.kind}: populations step the ARA's batched simulator, "
                "not gymnasium envs")
    if cfg.algo.dropout != 0:
        return (f"algo.dropout={cfg.algo.dropout}: dropout draws from the global torch RNG, "
                "which the members of a population cannot split")
    return None


def _param_count(sizes: Sequence[Sequence[int]]) -> int:
    return sum(a * b + b for layer in sizes for a, b in itertools.pairwise(layer))


def member_bytes(cfg: Config) -> int:
    """A member's memory in a population, roughly: its replay buffer rows (float32 obs,
    next obs, action, reward; bool terminated) and its networks' parameters (SAC and TD3:
    two critics) with target copies, Adam moments and gradients (5 float32 copies). The env
    state is negligible."""
    a = cfg.algo
    act_dim = 3
    row = (2 * OBS_DIM + act_dim + 1) * 4 + 1
    actor = [[OBS_DIM, *a.actor_hidden, act_dim]]
    critic = [[OBS_DIM, *a.critic_state_hidden], [act_dim, *a.critic_action_hidden],
              [a.critic_state_hidden[-1] + a.critic_action_hidden[-1],
               *a.critic_joint_hidden, 1]]
    critics = 2 if cfg.algo.name in ("sac", "td3") else 1  # twin critics
    return a.buffer_size * row + 5 * 4 * (_param_count(actor) + critics * _param_count(critic))


def plan(jobs: Sequence[Job], max_members: int, memory_budget_gb: float | None) -> list[Unit]:
    """The sweep's units, in the order of each group's first job: populations of jobs with
    equal :func:`group_key`, at most ``max_members`` each and split to fit
    ``memory_budget_gb``; solo units for the jobs :func:`why_solo` names."""
    units: list[Unit] = []
    groups: dict[str, list[Job]] = {}
    for job in jobs:
        if job.error is not None:
            continue
        assert job.typed is not None
        reason = why_solo(job.typed)
        if reason is not None:
            units.append(Unit([job], solo_reason=reason))
            continue
        key = group_key(to_primitive(job.typed))
        if key not in groups:
            groups[key] = []
            units.append(Unit(groups[key]))
        groups[key].append(job)
    out: list[Unit] = []
    for unit in units:
        if unit.solo_reason is not None:
            out.append(unit)
            continue
        size = max_members
        if memory_budget_gb is not None:
            assert unit.jobs[0].typed is not None
            per = member_bytes(unit.jobs[0].typed)
            fit = max(1, int(memory_budget_gb * 2**30 // per))
            if fit < min(size, len(unit.jobs)):
                log.info("a population of %d members needs ~%.2f GB (%.1f MB each), over "
                         "hydra.launcher.memory_budget_gb=%g: split into populations of %d",
                         len(unit.jobs), len(unit.jobs) * per / 2**30, per / 2**20,
                         memory_budget_gb, fit)
            size = min(size, fit)
        elif len(unit.jobs) > size:
            log.info("%d jobs share a population; hydra.launcher.max_members=%d splits them "
                     "into %d populations", len(unit.jobs), size, -(-len(unit.jobs) // size))
        for i in range(0, len(unit.jobs), size):
            chunk = unit.jobs[i:i + size]
            out.append(Unit(chunk, solo_reason="a population of one is a solo run"
                            if len(chunk) == 1 else None))
    return out


def fill(units: list[Unit], processes: int) -> list[Unit]:
    """Split populations into halves, the largest first, until there are ``processes`` of
    them to train side by side (or none has two members left), each half in the place of
    the population it came from. A population of K members in one process runs its update
    on all K at once whatever its threads; two of K/2 on one thread each keep two cores
    busier (``benchmarks/RESULTS.md``, "Population training")."""
    out = list(units)
    while True:
        pops = [i for i, u in enumerate(out) if u.solo_reason is None]
        if len(pops) >= processes:
            return out
        i = max(pops, key=lambda i: len(out[i].jobs), default=None)
        if i is None or len(out[i].jobs) < 4:  # halves of one member would run solo
            return out
        jobs = out[i].jobs
        half = -(-len(jobs) // 2)
        out[i:i + 1] = [Unit(jobs[:half]), Unit(jobs[half:])]


# ---------------------------------------------------------------------- preparing jobs
def compose_job(hydra_context: HydraContext, config: DictConfig, overrides: Sequence[str],
                idx: int) -> Job:
    """Job ``idx``'s config as Hydra's launchers compose it, with ``hydra.runtime.output_dir``
    set to its run dir (``hydra.sweep.dir``/``hydra.sweep.subdir``), as ``run_job`` sets it."""
    sweep_config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(sweep_config):
        sweep_config.hydra.job.id = f"{sweep_config.hydra.job.name}_{idx}"
        sweep_config.hydra.job.num = idx
    HydraConfig.instance().set_config(sweep_config)
    out = Path(str(OmegaConf.select(sweep_config, "hydra.sweep.dir")),
               str(OmegaConf.select(sweep_config, "hydra.sweep.subdir"))).absolute()
    with read_write(sweep_config.hydra.runtime), open_dict(sweep_config.hydra.runtime):
        sweep_config.hydra.runtime.output_dir = str(out)
    HydraConfig.instance().set_config(sweep_config)
    task_cfg = copy.deepcopy(sweep_config)
    with read_write(task_cfg), open_dict(task_cfg):
        del task_cfg["hydra"]
    return Job(idx, list(overrides), sweep_config, task_cfg, out)


def prepare(job: Job) -> None:
    """What :func:`egac.train.start` checks before a run, for a population member: the
    config validates, the run dir is writable and holds no other run. A run dir with
    checkpoints of this job (the sweep re-run into the same ``hydra.sweep.dir``) is resumed
    in place. Sets ``job.typed``, or ``job.error`` with the solo run's message."""
    run_dir = job.run_dir
    try:
        if job.task_cfg.get("resume") is None and checkpoints_newest_first(run_dir):
            for cfg in (job.task_cfg, job.config):
                with open_dict(cfg):
                    cfg.resume = str(run_dir)
            log.info("job %d: %s has checkpoints: resuming it", job.idx, run_dir)
        resume = job.task_cfg.get("resume")
        if resume is not None and Path(str(resume)).absolute() != run_dir:
            raise ConfigError(
                f"resume: a population member resumes in its own run dir ({run_dir}), got "
                f"{resume}; resume that run as a solo run (python -m egac.train resume=...)")
        if resume is None and (run_dir / "episodes.csv").exists():
            set_aside(job)
        job.typed = validate(job.task_cfg)
        check_writable(run_dir)
    except (ConfigError, FileExistsError, RunDirError) as e:
        job.error = e
        log.error("job %d (%s): %s", job.idx, " ".join(filter_overrides(job.overrides)), e)


def set_aside(job: Job) -> Path:
    """Move what a job killed before its first checkpoint left in its run dir (episodes,
    events, log) to ``<sweep dir>/.partial/<time>/<run name>/``, its ``episodes.csv``
    renamed ``episodes.csv.partial`` so that egac.analysis does not read it as a run: the
    job starts again from scratch, and nothing of the killed one is deleted."""
    sweep_dir = Path(str(OmegaConf.select(job.config, "hydra.sweep.dir"))).absolute()
    dest = sweep_dir / ".partial" / time.strftime("%Y%m%d-%H%M%S") / job.run_dir.name
    dest.mkdir(parents=True, exist_ok=True)
    for item in list(job.run_dir.iterdir()):
        if item.name == ".hydra":
            continue
        name = "episodes.csv.partial" if item.name == "episodes.csv" else item.name
        item.rename(dest / name)
    log.warning("job %d: %s holds a run killed before its first checkpoint; it starts "
                "again, and what the killed run wrote is in %s", job.idx, job.run_dir, dest)
    return dest


def _job_return(job: Job, value: Any, failed: bool) -> JobReturn:
    ret = JobReturn()
    ret.overrides = job.overrides
    ret.cfg = job.task_cfg
    ret.hydra_cfg = job.hydra_cfg if job.hydra_cfg is not None else job.config
    ret.working_dir = os.getcwd()
    ret.task_name = str(job.config.hydra.job.name)
    ret.status = JobStatus.FAILED if failed else JobStatus.COMPLETED
    ret.return_value = value
    return ret


def _console_logging(config: DictConfig) -> None:
    """The task's logging (``hydra.job_logging``) without its file handler: the launcher's
    own lines go to the console, each member's to its run dir (:class:`_MemberLogs`)."""
    job_logging = OmegaConf.to_container(config.hydra.job_logging, resolve=True)
    assert isinstance(job_logging, dict)
    handlers = job_logging.get("handlers", {})
    files = [name for name, h in handlers.items() if "filename" in h]
    for name in files:
        del handlers[name]
    root = job_logging.get("root", {})
    root["handlers"] = [h for h in root.get("handlers", []) if h not in files]
    configure_log(OmegaConf.create(job_logging), config.hydra.verbose)


class _MemberLogs:
    """Each member's ``<job name>.log`` in its run dir, as a solo job has it: the
    population's log lines go to every member's file while it trains."""

    def __init__(self, jobs: Sequence[Job]) -> None:
        fmt = logging.Formatter("[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
        self.handlers = []
        for job in jobs:
            h = logging.FileHandler(job.run_dir / f"{job.config.hydra.job.name}.log")
            h.setFormatter(fmt)
            self.handlers.append(h)

    def __enter__(self) -> _MemberLogs:
        for h in self.handlers:
            logging.getLogger().addHandler(h)
        return self

    def __exit__(self, *exc: object) -> None:
        for h in self.handlers:
            logging.getLogger().removeHandler(h)
            h.close()


def train_unit(unit: Unit, impl: str, threads: int) -> list[JobReturn]:
    """Train one population; its members' job returns, in order."""
    jobs = unit.jobs
    for job in jobs:
        job.run_dir.mkdir(parents=True, exist_ok=True)
        HydraConfig.instance().set_config(job.config)
        job.hydra_cfg = copy.deepcopy(HydraConfig.instance().cfg)
        write_record(job.run_dir, job.task_cfg)
    torch.set_num_threads(threads)
    configs = [job.typed for job in jobs]
    assert all(c is not None for c in configs)
    with _MemberLogs(jobs):
        c = configs[0]
        assert c is not None
        log.info("population of %d members: algo=%s device=%s threads=%d num_envs=%d "
                 "(each), impl=%s", len(jobs), c.algo.name, c.device, threads,
                 c.env.num_envs, impl)
        for job in jobs:
            log.info("  member %d: job %d, %s", jobs.index(job), job.idx, job.run_dir)
        t0 = time.perf_counter()
        try:
            results: list[Any] = train_population(
                configs, [j.run_dir for j in jobs], impl)  # type: ignore[arg-type]
        except (ConfigError, CheckpointError, FileExistsError, RunDirError) as e:
            # Refused before any training (a resume without a common checkpoint step, say):
            # every job of this population fails with the message; other units go on.
            log.error("population of jobs %s refused: %s",
                      ", ".join(str(j.idx) for j in jobs), e)
            results = [e] * len(jobs)
        log.info("population of %d members done in %.1f s", len(jobs), time.perf_counter() - t0)
    out = []
    for job, result in zip(jobs, results, strict=True):
        if isinstance(result, BaseException):
            log.error("job %d (%s): %s", job.idx, job.run_dir, result)
            out.append(_job_return(job, result, failed=True))
        else:
            out.append(_job_return(job, result.stats.get("rollout/ep_rew_mean"), failed=False))
    return out


def _train_unit_in_worker(jobs: list[Job], impl: str, threads: int) -> list[JobReturn]:
    """:func:`train_unit` in a worker process (``processes`` > 1), its console lines on the
    launcher's stderr."""
    _console_logging(jobs[0].config)
    return train_unit(Unit(jobs), impl, threads)


def launch(hydra_context: HydraContext, config: DictConfig, task_function: TaskFunction,
           job_overrides: Sequence[Sequence[str]], initial_job_idx: int, *, impl: str,
           max_members: int, memory_budget_gb: float | None, threads: int,
           processes: int = 1, run_solo: Callable[..., JobReturn] = run_job,
           backend: str = "processes", submitit: dict[str, Any] | None = None,
           ray: dict[str, Any] | None = None) -> list[JobReturn]:
    """Run the sweep's jobs as populations (module doc); one :class:`JobReturn` per job, in
    the order of ``job_overrides``. ``processes``: populations trained side by side (0:
    one per usable core), each with ``threads`` torch threads (0: one process takes
    $OMP_NUM_THREADS, else the usable cores; several share the usable cores out).
    ``backend="submitit"``: every unit is a submitit job instead (SLURM or this machine,
    the ``submitit`` options; :mod:`egac.population.submit`), ``threads`` 0 resolved on
    the node; ``backend="ray"``: every unit a Ray task (the ``ray`` options)."""
    configure_log(config.hydra.hydra_logging, config.hydra.verbose)
    sweep_dir = Path(str(config.hydra.sweep.dir))
    sweep_dir.mkdir(parents=True, exist_ok=True)
    # backend=submitit: an executor that cannot be made is refused before any job starts.
    ex = submit.executor(submitit or {}) if backend == "submitit" else None
    if backend == "ray":
        submit.check_ray(ray or {})
    usable = provenance.usable_cores()
    processes = processes or usable
    if backend == "processes":  # elsewhere 0 is resolved where the population trains
        threads = threads or (resolve_threads(0) if processes == 1
                              else max(1, usable // processes))
    jobs = [compose_job(hydra_context, config, overrides, initial_job_idx + i)
            for i, overrides in enumerate(job_overrides)]
    _console_logging(jobs[0].config)
    for job in jobs:
        prepare(job)
    units = plan(jobs, max_members, memory_budget_gb)
    if processes > 1 and backend == "processes":
        units = fill(units, processes)
    log.info("population launcher: %d jobs in %d units, sweep dir %s", len(jobs),
             len(units), sweep_dir)
    returns: dict[int, JobReturn] = {
        job.idx: _job_return(job, job.error, failed=True) for job in jobs
        if job.error is not None}
    if ex is not None:
        returns.update(submit.run_units(ex, units, submitit or {}, hydra_context,
                                        task_function, impl, threads))
        return [returns[initial_job_idx + i] for i in range(len(job_overrides))]
    if backend == "ray":
        returns.update(submit.run_units_ray(units, ray or {}, hydra_context, task_function,
                                            impl, threads))
        return [returns[initial_job_idx + i] for i in range(len(job_overrides))]
    pops = [u for u in units if u.solo_reason is None]
    solos = [u for u in units if u.solo_reason is not None]
    pool = None
    futures: list[tuple[Unit, Future[list[JobReturn]]]] = []
    if processes > 1 and len(pops) > 1:
        # The solo jobs run here meanwhile, so they take one of the processes.
        workers = min(len(pops), max(1, processes - bool(solos)))
        log.info("%d populations side by side in %d worker processes, %d torch thread%s "
                 "each", len(pops), workers, threads, "s" * (threads > 1))
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        for n, unit in enumerate(units):  # the workers' populations first, then the rest here
            if pool is not None and unit.solo_reason is None:
                log.info("unit %d/%d: jobs %s as one population (in a worker)", n + 1,
                         len(units), ", ".join(str(j.idx) for j in unit.jobs))
                futures.append((unit, pool.submit(_train_unit_in_worker, unit.jobs, impl,
                                                  threads)))
        for n, unit in enumerate(units):
            if unit.solo_reason is not None:
                job = unit.jobs[0]
                log.info("unit %d/%d: job %d runs solo (%s)", n + 1, len(units), job.idx,
                         unit.solo_reason)
                returns[job.idx] = run_solo(hydra_context=hydra_context, config=job.config,
                                            task_function=task_function,
                                            job_dir_key="hydra.sweep.dir",
                                            job_subdir_key="hydra.sweep.subdir")
                _console_logging(jobs[0].config)  # run_job left its job's log file attached
            elif pool is None:
                log.info("unit %d/%d: jobs %s as one population", n + 1, len(units),
                         ", ".join(str(j.idx) for j in unit.jobs))
                for job, ret in zip(unit.jobs, train_unit(unit, impl, threads), strict=True):
                    returns[job.idx] = ret
        for unit, future in futures:
            for job, ret in zip(unit.jobs, future.result(), strict=True):
                returns[job.idx] = ret
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return [returns[initial_job_idx + i] for i in range(len(job_overrides))]
