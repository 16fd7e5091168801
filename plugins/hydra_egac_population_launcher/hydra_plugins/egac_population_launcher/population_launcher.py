"""The population launcher plugin: ``python -m egac.train -m ... hydra/launcher=population``.

Jobs that can share one computation (same learner, networks, batch and buffer size, env,
total steps, device; members differ only in :data:`egac.population.trainer.MEMBER_KEYS`:
seed, learning rates, γ, τ, exploration noise, the Eg-ac guide's keys ...) train as one
population in this process; the others run as solo jobs, one after another. The work is in
:mod:`egac.population.sweep`; the README's "Population sweeps" says when to use it.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Dict, Optional  # noqa: UP035 (see the import note)

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

# No `from __future__ import annotations` here: Hydra's plugin scan executes this module
# outside sys.modules, where dataclasses cannot resolve string annotations.


@dataclass
class PopulationLauncherConf:
    _target_: str = ("hydra_plugins.egac_population_launcher.population_launcher."
                     "PopulationLauncher")
    max_members: int = 64
    """The most members one population holds; a larger group is split."""
    memory_budget_gb: Optional[float] = None  # noqa: UP045 (see the import note)
    """Split a group into populations whose replay buffers and network states fit this many
    GB (null: no limit but ``max_members``)."""
    threads: int = 0
    """torch intra-op threads of a population (0: $OMP_NUM_THREADS, else all usable cores,
    shared out among the ``processes``)."""
    processes: int = 1
    """Populations trained side by side, each in a worker process (0: one per usable core);
    a sweep with fewer populations than processes has its largest split in halves."""
    impl: str = "bmm"
    """The batched update: ``bmm`` (stacked weights, batched products) or ``vmap``
    (torch.func over the solo networks); see egac/population/learner.py."""
    backend: str = "processes"
    """Where the populations train: ``processes`` (this machine: the launcher's process,
    or ``processes`` workers), ``submitit`` (each population, and each solo job, one
    submitit job: SLURM or this machine; ``hydra/launcher=population_slurm``,
    ``population_submitit_local``) or ``ray`` (each one Ray task;
    ``hydra/launcher=population_ray``); egac/population/submit.py."""
    submitit: Dict[str, Any] = field(default_factory=dict)  # noqa: UP006
    """backend=submitit: ``cluster`` (local | slurm | debug), ``folder`` (submitit's job
    files and logs) and any parameter of submitit's ``AutoExecutor.update_parameters``
    (``timeout_min``, ``cpus_per_task``, ``gpus_per_node``, ``mem_gb``,
    ``slurm_partition`` …; null ones are left out)."""
    ray: Dict[str, Any] = field(default_factory=dict)  # noqa: UP006
    """backend=ray: ``init`` (keyword arguments of ``ray.init``: ``address`` null starts a
    local cluster) and ``remote`` (of ``ray.remote``: each task's ``num_cpus``,
    ``num_gpus``)."""


def _plain(block: Any) -> dict[str, Any]:
    from omegaconf import OmegaConf

    if block is None:
        return {}
    if OmegaConf.is_config(block):
        return OmegaConf.to_container(block, resolve=True)
    return dict(block)


ConfigStore.instance().store(group="hydra/launcher", name="population",
                             node=PopulationLauncherConf, provider="egac")


class PopulationLauncher(Launcher):
    def __init__(self, max_members: int = 64, memory_budget_gb: float | None = None,
                 threads: int = 0, impl: str = "bmm", processes: int = 1,
                 backend: str = "processes", submitit: Any = None, ray: Any = None) -> None:
        if max_members < 1:
            raise ValueError(f"hydra.launcher.max_members: must be >= 1, got {max_members}")
        if memory_budget_gb is not None and not memory_budget_gb > 0:
            raise ValueError("hydra.launcher.memory_budget_gb: must be > 0 or null, got "
                             f"{memory_budget_gb}")
        if threads < 0:
            raise ValueError(f"hydra.launcher.threads: must be >= 0, got {threads}")
        if processes < 0:
            raise ValueError(f"hydra.launcher.processes: must be >= 0, got {processes}")
        if impl not in ("bmm", "vmap"):
            raise ValueError(f"hydra.launcher.impl: must be bmm or vmap, got {impl!r}")
        if backend not in ("processes", "submitit", "ray"):
            raise ValueError("hydra.launcher.backend: must be processes, submitit or ray, "
                             f"got {backend!r}")
        options, ray_options = _plain(submitit), _plain(ray)
        if backend != "processes" and processes != 1:
            raise ValueError(
                f"hydra.launcher.processes: {processes} workers on this machine, but "
                f"backend={backend} runs every population as its own {backend} job; leave "
                "processes at 1 (and give each job its cores in the backend's block)")
        if backend != "processes":
            from egac.population.submit import require

            require(backend)
        if backend == "ray":
            from egac.population.submit import check_ray

            check_ray(ray_options)
        if backend == "submitit":
            from egac.population.submit import check_executor

            check_executor(options)  # a cluster that is not there, a parameter misspelt
        self.options: dict[str, Any] = dict(max_members=max_members,
                                            memory_budget_gb=memory_budget_gb,
                                            threads=threads, impl=impl, processes=processes,
                                            backend=backend, submitit=options,
                                            ray=ray_options)
        self.config: Optional[DictConfig] = None  # noqa: UP045
        self.task_function: Optional[TaskFunction] = None  # noqa: UP045
        self.hydra_context: Optional[HydraContext] = None  # noqa: UP045

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction,
              config: DictConfig) -> None:
        self.config = config
        self.task_function = task_function
        self.hydra_context = hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int
               ) -> Sequence[JobReturn]:
        # Imported here: Hydra imports every plugin module at start-up, for any command.
        from egac.population.sweep import launch

        assert self.config is not None and self.task_function is not None
        assert self.hydra_context is not None
        return launch(self.hydra_context, self.config, self.task_function, job_overrides,
                      initial_job_idx, **self.options)
