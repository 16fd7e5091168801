"""The configuration schema of a training run, registered in Hydra's ConfigStore.

The YAML files under ``conf/`` (shipped as the package ``egac.conf``) sit on top of the
dataclasses here, so Hydra rejects a wrong type or an unknown key while it composes the
config, naming the key (``full_key: algo.lr_actor``). Range checks that a type cannot
express (a negative learning rate, γ outside [0, 1], a batch larger than the buffer) run in
:func:`validate` before anything is built; each raises a :class:`ConfigError` whose message
starts with the dotted key.

Learners are registered once, in :data:`ALGOS`. Adding one (Eg-ac:
``"egac": AlgoSpec(EgACConfig, EgAC)``) takes a config dataclass with ``validate(prefix)``,
a learner class built as ``Learner(obs_dim, act_dim, action_bound, cfg, device, seed)``,
an entry in :data:`ALGOS`, and a file ``conf/algo/<name>.yaml`` whose defaults list starts
with ``/_schema_algo_<name>@_here_`` and which sets ``name: <name>``. The schema node is
the config class plus a ``name`` field and the guide's keys (:class:`GuideConfig`: ``guide``,
``encourager``, ``arc``, ``hrlp``, ``residual``, ``jsrl``, ``demos``, those the class lacks);
it is stored outside the ``algo`` group, so ``--help`` and the missing-``+algo`` message
list only the YAML choices.

Guides: ``guide=<name>`` (``conf/guide/<name>.yaml``, ``# @package algo``) sets
``algo.guide``. It sits in the primary defaults list as ``guide: null``, so it merges
before the ``+algo`` choice appended after it; the schema's ``guide`` is ``???`` so the
learner's schema does not overwrite the choice, and :func:`validate` fills in the
learner's own guide (:attr:`AlgoSpec.guide`) where none was chosen.
"""

from __future__ import annotations

import dataclasses
import os
import re
import typing
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from hydra.errors import MissingConfigException, OverrideParseException
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf, read_write
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

from egac import provenance
from egac.algos.base import Learner
from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.egac import EgAC, EgACConfig
from egac.algos.guided import GuideConfig, Guided, check_guide, guide_config_of
from egac.algos.sac import SAC, SACConfig
from egac.algos.td3 import TD3, TD3Config
from egac.checks import ConfigError, check, check_finite
from egac.sim.config import DisturbanceConfig, EnvConfig, TargetConfig


@dataclass(frozen=True)
class AlgoSpec:
    """One learner: its config schema and the class the trainer builds from it."""

    config: type
    """Dataclass under ``conf/algo/<name>.yaml``, with ``validate(prefix)``."""
    learner: type
    """Built as ``learner(obs_dim, act_dim, action_bound, cfg, device, seed)``."""
    guide: str = "none"
    """The guide the learner itself runs (``arc`` for Eg-ac): ``guide=`` may only repeat
    it. With another guide, :func:`make_learner` wraps the learner in :class:`Guided`."""


ALGOS: dict[str, AlgoSpec] = {
    "ddpg": AlgoSpec(DDPGConfig, DDPG),
    "sac": AlgoSpec(SACConfig, SAC),
    "egac": AlgoSpec(EgACConfig, EgAC, guide="arc"),
    "td3": AlgoSpec(TD3Config, TD3),
}
"""The learners ``+algo=<name>`` can choose; ``algo.name`` in the config is the key."""


def make_learner(algo: Any, obs_dim: int, act_dim: int, action_bound: float,
                 device: torch.device | str = "cpu", seed: int = 0) -> Learner:
    """The learner of a validated ``algo`` config: ``ALGOS[algo.name].learner``, wrapped
    in :class:`Guided` when ``algo.guide`` is another guide than its own."""
    spec = ALGOS[algo.name]
    guide = guide_config_of(algo)
    if guide.guide in (spec.guide, "none"):
        return spec.learner(obs_dim, act_dim, action_bound, algo, device, seed)
    return Guided.build(spec.learner, obs_dim, act_dim, action_bound, algo, guide, device,
                        seed)


MAX_UPDATES_PER_STEP = 1000.0
"""Bound of ``train.updates_per_step``: beyond it a run of the default length would take
weeks, so a larger value is a typo, not a plan."""


@dataclass
class TrainConfig:
    """The shared training loop (:mod:`egac.trainer`).

    Warm-up is the learner's own ``algo.learning_starts`` (random actions, no updates until
    then), so there is one key for it, not two that must agree.
    """

    total_steps: int = 20_000
    """N, setting 3: environment transitions to collect, summed over ``env.num_envs``."""
    updates_per_step: float = 1.0
    """Gradient updates per collected transition (the UTD ratio); fractions accumulate."""
    log_interval: int = 200
    """Write TensorBoard scalars and episode rows every this many transitions."""
    stats_window: int = 100
    """``rollout/*`` means run over this many most recent episodes (as in SB3)."""
    checkpoint_interval: int = 5_000
    """Save a checkpoint every this many transitions (0: only at the end)."""
    save_buffer: bool = True
    """Put the filled part of the replay buffer in checkpoints, so ``resume=`` continues
    exactly (89 bytes per stored transition). ``false``: smaller checkpoints, but a resumed
    run refills the buffer to ``algo.learning_starts`` and no longer matches."""
    progress_bar: bool = True
    """Show a tqdm bar with steps/s and the recent mean return."""
    final_eval_episodes: int = 64
    """Held-out episodes for the trained policy, random and the encourager at the end (0: off)."""

    def validate(self, prefix: str = "train") -> None:
        check_finite(self, prefix)
        check(self.total_steps >= 1, f"{prefix}.total_steps",
              f"must be >= 1, got {self.total_steps}")
        check(self.updates_per_step > 0, f"{prefix}.updates_per_step",
              f"must be > 0, got {self.updates_per_step}")
        check(self.updates_per_step <= MAX_UPDATES_PER_STEP, f"{prefix}.updates_per_step",
              f"must be <= {MAX_UPDATES_PER_STEP} (high-UTD methods use up to 20), "
              f"got {self.updates_per_step}")
        check(self.log_interval >= 1, f"{prefix}.log_interval",
              f"must be >= 1, got {self.log_interval}")
        check(self.stats_window >= 1, f"{prefix}.stats_window",
              f"must be >= 1, got {self.stats_window}")
        check(self.checkpoint_interval >= 0, f"{prefix}.checkpoint_interval",
              f"must be >= 0 (0: only at the end), got {self.checkpoint_interval}")
        check(self.final_eval_episodes >= 0, f"{prefix}.final_eval_episodes",
              f"must be >= 0 (0: no final evaluation), got {self.final_eval_episodes}")


@dataclass
class Config:
    """A training run: ``python -m egac.train +algo=<name> [key=value ...]``."""

    seed: int = 0
    """Seeds python, numpy and torch, the env, the replay buffer and the learner."""
    device: str = "auto"
    """auto (cuda when available, else cpu), cpu, cuda or cuda:<index>."""
    threads: int = 1
    """torch intra-op threads. The networks are small, so one thread is about as fast as
    several, and parallel sweeps never oversubscribe the cores (with 2 threads on 2 busy
    cores an update measured 10-50x slower). 0: $OMP_NUM_THREADS if set, else all cores."""
    flush_denormal: bool | None = None
    """Flush subnormal floats to zero on the CPU (FTZ/DAZ, on every torch thread;
    :mod:`egac.numerics`). Training builds up subnormals (in Adam's moments), which x86
    float units compute slowly: a 16-run Eg-ac sweep ran 1.5x faster with it, every run
    the same bit for bit (benchmarks/RESULTS.md). null: on where the CPU and process allow
    it, else off with a warning; true: on, or an error saying why not; false: off. Set
    while the run trains only; the process's mode is put back after."""
    retain_heap: bool | None = None
    """Keep freed memory for reuse (glibc's malloc: blocks below 32 MiB stay on the heap,
    which is not trimmed while the run trains; :mod:`egac.heap`). Without it a
    population's update faults in fresh pages for its large buffers at every step (a
    solo run's are small enough not to); with it, the same numbers bit for bit, faster
    (benchmarks/RESULTS.md, "Page faults"). null: on where the C library is glibc, else
    off; true: on, or an error saying why not; false: not set by this run. It stays set
    for the process's life (glibc has no way back); each run hands its free memory back
    to the kernel at its end."""
    resume: str | None = None
    """Checkpoint file, or a run directory / its checkpoints/ (latest step), to continue."""
    train: TrainConfig = field(default_factory=TrainConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    algo: Any = MISSING
    """Chosen on the command line with ``+algo=<name>``; see :data:`ALGOS`."""


def _algo_schema(name: str, cls: type) -> type:
    """``cls`` plus a ``name`` field, the key into :data:`ALGOS`, and the fields of
    :class:`GuideConfig` it lacks, ``guide`` as ``???`` (module doc).

    The subclass is a module attribute, so configs typed with it pickle by reference (as
    the joblib and submitit launchers need).
    """
    own = {f.name for f in dataclasses.fields(cls)}
    types = typing.get_type_hints(GuideConfig)
    guide_fields = [(f.name, types[f.name], field(default=MISSING) if f.name == "guide"
                     else field(default_factory=f.default_factory))
                    for f in dataclasses.fields(GuideConfig) if f.name not in own]
    schema = dataclasses.make_dataclass(
        f"{cls.__name__}Schema", [("name", str, field(default=name)), *guide_fields],
        bases=(cls,)
    )
    schema.__module__ = __name__
    globals()[schema.__name__] = schema
    return schema


def _config_schema() -> DictConfig:
    """:class:`Config` with ``algo`` an open node that holds only ``name: ???``.

    In a multirun Hydra composes the sweep's own config without the swept groups, so with
    ``-m +algo=ddpg,sac algo.compile=false`` it applies ``algo.compile`` where no learner
    is chosen yet; an open node takes the key there (the jobs compose their learner's
    typed node as a single run does). A typo in an ``algo`` key then passes Hydra, and
    :func:`validate` names it as an unknown key; ``name: ???`` is how it sees that no
    ``+algo=`` was given.
    """
    schema = OmegaConf.structured(Config)
    schema.algo = DictConfig({"name": MISSING}, flags={"struct": False})
    return schema


def register_configs() -> None:
    """Store the schema nodes the YAML files build on (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=_config_schema())
    for name, spec in ALGOS.items():
        cs.store(name=f"_schema_algo_{name}", node=_algo_schema(name, spec.config))


register_configs()


def algo_choices() -> list[str]:
    """The options of ``+algo=``: the YAML files of the ``algo`` group."""
    group = resources.files("egac.conf") / "algo"
    return sorted(p.name.removesuffix(".yaml") for p in group.iterdir()
                  if p.name.endswith(".yaml"))


def missing_algo_message() -> str:
    choices = algo_choices()
    return (
        "no learner chosen: add +algo=<name> to the command line, one of: "
        f"{', '.join(choices)}\n  e.g. python -m egac.train +algo={choices[0]}"
    )


def _unknown_keys(node: DictConfig, schema: Any, prefix: str) -> list[str]:
    """Dotted keys of ``node`` that the dataclass ``schema`` does not declare."""
    if not dataclasses.is_dataclass(schema):
        return []
    fields = {f.name: f for f in dataclasses.fields(schema)}
    bad = []
    for key in node:
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if key not in fields:
            bad.append(dotted)
            continue
        if OmegaConf.is_missing(node, key):
            continue
        child = node[key]
        if isinstance(child, DictConfig):
            bad += _unknown_keys(child, OmegaConf.get_type(child), dotted)
    return bad


def check_known_keys(node: DictConfig, schema: type) -> None:
    """Raise :class:`ConfigError` naming the first key of ``node``, at any depth, that the
    dataclass ``schema`` (the root of a composed config: :class:`Config`, or the
    evaluation's) does not declare.

    Hydra already refuses unknown keys in the YAML files and in ``key=value`` overrides;
    ``+key=value`` slips into a typed node all the same, and ``OmegaConf.to_object``
    would drop it silently.
    """
    unknown = _unknown_keys(node, schema, "")
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown key (not in the schema); "
                          "check the spelling or drop the leading '+'")


def composition_error(ex: BaseException) -> ConfigError:
    """Hydra's error about the command line (a wrong type, an unknown key, a missing group
    option, an unparsable override) as one :class:`ConfigError` line naming the key.

    Hydra prints these over 5-7 lines (its message, OmegaConf's with ``full_key``,
    ``object_type``, and a hint about ``HYDRA_FULL_ERROR``); the key is in the cause.
    """
    cause = ex.__cause__
    if isinstance(ex, MissingConfigException) and ex.missing_cfg_file:
        group, _, option = ex.missing_cfg_file.rpartition("/")
        choices = f", one of: {', '.join(ex.options)}" if ex.options else ""
        return ConfigError(f"{group or option}: no option {option!r}{choices}")
    if isinstance(ex, OverrideParseException):
        key = ex.override.split("=", 1)[0].lstrip("+~")
        return ConfigError(f"{key}: cannot parse the override {ex.override!r}: "
                           f"{_first_line(ex.message)}")
    if isinstance(cause, OmegaConfBaseException) and getattr(cause, "full_key", None):
        if isinstance(cause, ConfigAttributeError | ConfigKeyError):
            return ConfigError(f"{cause.full_key}: unknown key (not in the schema); "
                               "check the spelling")
        return ConfigError(f"{cause.full_key}: {_first_line(str(cause))}")
    return ConfigError(f"config: {_first_line(str(ex))}")


def _first_line(text: str) -> str:
    return next((line.strip() for line in text.splitlines() if line.strip()), text)


def validate(cfg: DictConfig | Config) -> Config:
    """Check a composed config and return it as typed dataclasses.

    Raises :class:`ConfigError` naming the key: no ``+algo=``, unknown keys, out-of-range
    values (each part's own ``validate``) and the checks across parts.
    """
    if isinstance(cfg, Config):
        cfg = OmegaConf.structured(cfg)
    if ("algo" not in cfg or OmegaConf.is_missing(cfg, "algo")
            or OmegaConf.is_missing(cfg.algo, "name")):
        raise ConfigError(f"algo: {missing_algo_message()}")
    check_known_keys(cfg, Config)
    name = cfg.algo.get("name")
    if name in ALGOS and OmegaConf.is_missing(cfg.algo, "guide"):
        with read_write(cfg.algo):
            cfg.algo.guide = ALGOS[name].guide  # no guide= given: the learner's own
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ConfigError(f"{missing[0]}: missing mandatory value")
    if name not in ALGOS:
        raise ConfigError(f"algo.name: must be one of {', '.join(sorted(ALGOS))}, got {name!r}")
    obj: Config = OmegaConf.to_object(cfg)  # type: ignore[assignment]
    spec = ALGOS[name]
    if not isinstance(obj.algo, spec.config):
        raise ConfigError(f"algo.name: {name!r} needs a {spec.config.__name__} config, this one "
                          f"is a {type(obj.algo).__name__} (wrong algo YAML?)")
    # NaN and inf first, whatever part they are in: a range check alone lets inf through.
    check_finite(obj)
    obj.train.validate("train")
    obj.env.validate("env")  # before the check below: a bad env.kind is named as such
    guide = guide_config_of(obj.algo).guide
    ara_only, who = getattr(spec.learner, "ARA_ONLY", None), name
    if ara_only is None and guide != "none":
        ara_only, who = Guided.ARA_ONLY, f"{name} guide={guide}"
    check(ara_only is None or obj.env.kind == "ara", "env",
          f"+algo={who} trains on the ARA only (env=default), not env.kind="
          f"{obj.env.kind!r}: {ara_only}")
    obj.target.validate("target")
    obj.disturbance.validate("disturbance")
    obj.target.check_reach(obj.disturbance.max_displacement(), "target")
    obj.algo.validate("algo")
    check_guide(obj.algo, name, spec.guide)

    check(0 <= obj.seed < 2**32, "seed", f"must be in [0, 2**32), got {obj.seed}")
    check(obj.threads >= 0, "threads", f"must be >= 0 (0: automatic), got {obj.threads}")
    check(_DEVICE_RE.fullmatch(obj.device) is not None, "device",
          f"must be auto, cpu, cuda or cuda:<index>, got {obj.device!r}")
    a = obj.algo
    check(a.batch_size <= a.buffer_size, "algo.batch_size",
          f"must be <= algo.buffer_size ({a.buffer_size}), got {a.batch_size}")
    check(obj.env.num_envs <= a.buffer_size, "env.num_envs",
          f"must be <= algo.buffer_size ({a.buffer_size}), got {obj.env.num_envs}")
    check(a.learning_starts <= a.buffer_size, "algo.learning_starts",
          f"must be <= algo.buffer_size ({a.buffer_size}), got {a.learning_starts}")
    check(a.learning_starts < obj.train.total_steps, "algo.learning_starts",
          f"must be < train.total_steps ({obj.train.total_steps}) or nothing is learned, "
          f"got {a.learning_starts}")
    if guide == "jsrl":
        # More episodes than the window ending in one step would overwrite each other.
        check(a.jsrl.window >= obj.env.num_envs, "algo.jsrl.window",
              f"must be >= env.num_envs ({obj.env.num_envs}), got {a.jsrl.window}")
    if guide == "demos":
        check(a.demos.steps <= a.buffer_size, "algo.demos.steps",
              f"must be <= algo.buffer_size ({a.buffer_size}) or demos are overwritten "
              f"before learning starts, got {a.demos.steps}")
        check(a.demos.steps < obj.train.total_steps, "algo.demos.steps",
              f"must be < train.total_steps ({obj.train.total_steps}) or nothing is "
              f"learned, got {a.demos.steps}")
    check_env_and_scenario(obj.env, obj.target, obj.disturbance)
    return obj


def check_env_and_scenario(env: EnvConfig, target: TargetConfig,
                           disturbance: DisturbanceConfig) -> None:
    """The checks across the env and the scenario it tracks (training's and evaluation's)."""
    if env.action_mode == "delta_position":
        # The commanded end effector moves at most action_bound per control period.
        top = env.action_bound / env.control_dt
        check(target.speed <= top, "target.speed",
              f"must be <= env.action_bound / env.control_dt ({top:.3g} m/s, the fastest "
              f"the arm is commanded to move), got {target.speed}")
    if disturbance.kind == "base_sway":
        # The sway's acceleration is held over a control period (evaluated at its middle);
        # faster than the Nyquist frequency of the control rate it is aliased noise.
        nyquist = 0.5 / env.control_dt
        check(all(f < nyquist for f in disturbance.frequency), "disturbance.frequency",
              f"must be below 1 / (2 env.control_dt) = {nyquist:.3g} Hz, got "
              f"{list(disturbance.frequency)}")


_DEVICE_RE = re.compile(r"auto|cpu|cuda(:\d+)?")


def resolve_device(spec: str) -> torch.device:
    """``auto`` → cuda if available, else cpu; ``cuda``/``cuda:N`` must exist."""
    if _DEVICE_RE.fullmatch(spec) is None:
        raise ConfigError(f"device: must be auto, cpu, cuda or cuda:<index>, got {spec!r}")
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if spec == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        why = ("this torch is built without CUDA" if torch.version.cuda is None
               else "no CUDA GPU is visible")
        raise ConfigError(f"device: {spec!r} was asked for but {why}; "
                          "use device=cpu or device=auto")
    dev = torch.device(spec)
    count = torch.cuda.device_count()
    if dev.index is not None and dev.index >= count:
        raise ConfigError(f"device: {spec!r} was asked for but only {count} CUDA device(s) "
                          f"are visible (cuda:0..cuda:{count - 1})")
    return dev


def resolve_threads(threads: int) -> int:
    """Intra-op threads for torch: ``threads``, else $OMP_NUM_THREADS, else usable cores."""
    if threads > 0:
        return threads
    env = os.environ.get("OMP_NUM_THREADS", "")
    if env.isdigit() and int(env) > 0:
        return int(env)
    return provenance.usable_cores()


def to_primitive(cfg: DictConfig | ListConfig | Config) -> dict[str, Any]:
    """The config as plain dicts, lists and scalars (for checkpoints and hparams)."""
    if not isinstance(cfg, DictConfig | ListConfig):
        cfg = OmegaConf.structured(cfg)
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
