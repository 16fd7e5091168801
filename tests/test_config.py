"""The Hydra config and its schema: composition, validation messages, device and threads."""

from __future__ import annotations

import dataclasses
import math
import re
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml
from hydra.errors import ConfigCompositionException
from hypothesis import given, settings
from hypothesis import strategies as st
from omegaconf import DictConfig, ListConfig, OmegaConf

import egac.config as config_mod
from egac.algos.guided import GuideConfig
from egac.compose import compose, compose_config
from egac.config import (
    ALGOS,
    Config,
    ConfigError,
    TrainConfig,
    algo_choices,
    resolve_device,
    resolve_threads,
    validate,
)
from egac.sim.config import DisturbanceConfig, DynamicsConfig, EnvConfig, TargetConfig
from egac.sim.targets import path_distance_range


def make(*overrides: str, algo: str | None = "ddpg") -> DictConfig:
    extra = [f"+algo={algo}"] if algo else []
    return compose([*extra, *overrides])


def error_text(exc: BaseException) -> str:
    """An exception's message with its causes (Hydra wraps OmegaConf's errors)."""
    parts = []
    while exc is not None:
        parts.append(str(exc))
        exc = exc.__cause__ or exc.__context__
    return "\n".join(parts)


def test_algo_yamls_and_registry_agree() -> None:
    assert set(algo_choices()) == set(ALGOS)


@pytest.mark.parametrize("name", sorted(ALGOS))
def test_every_algo_composes_into_its_schema(name: str) -> None:
    typed = validate(make(algo=name))
    assert typed.algo.name == name
    assert isinstance(typed.algo, ALGOS[name].config)


@pytest.mark.parametrize("name", sorted(ALGOS))
def test_composed_defaults_are_the_dataclass_defaults(name: str) -> None:
    composed = OmegaConf.to_container(make(algo=name))
    expected = OmegaConf.to_container(OmegaConf.structured(Config(algo=ALGOS[name].config())))
    expected["algo"]["name"] = name  # type: ignore[index]
    # The guide's keys the learner's config lacks (egac/config.py `_algo_schema`), with
    # `guide: ???` until validate fills in the learner's own guide.
    guide = OmegaConf.to_container(OmegaConf.structured(GuideConfig(guide="???")))
    for key, value in guide.items():  # type: ignore[union-attr]
        expected["algo"].setdefault(key, value)  # type: ignore[index, union-attr]
    assert composed == expected


def test_a_changed_dataclass_default_shows_through(monkeypatch: pytest.MonkeyPatch) -> None:
    """No YAML value shadows a default, so editing the dataclass is the whole change."""
    fields = {f.name: f for f in dataclasses.fields(Config)}
    monkeypatch.setattr(fields["seed"], "default", 7)
    monkeypatch.setattr(fields["train"], "default_factory", lambda: TrainConfig(total_steps=123))
    config_mod.register_configs()
    try:
        cfg = make()
        assert (cfg.seed, cfg.train.total_steps) == (7, 123)
    finally:
        monkeypatch.undo()
        config_mod.register_configs()
    assert make().seed == 0


ON_PURPOSE = {
    "algo": {"name"},  # the learner the option names, the key into ALGOS
    "env": {"kind"},  # ara or gym, whatever EnvConfig's default is
    "target": {"kind"},  # the kind the option names, whatever TargetConfig's default is
    "disturbance": {"kind"},
    "guide": {"guide"},  # algo.guide (`# @package algo`): the guide the option names
    "evaluate.yaml": {"target.kind", "disturbance.kind"},  # follow experiment_kind
}
"""The values a YAML file under conf/ may set; every other value is a dataclass default.
experiment/ (presets that override on purpose) and hydra/ (Hydra's own settings) aside."""


def _leaf_keys(node: dict[str, Any], prefix: str = "") -> set[str]:
    keys = set()
    for k, v in node.items():
        dotted = f"{prefix}{k}"
        keys |= _leaf_keys(v, f"{dotted}.") if isinstance(v, dict) else {dotted}
    return keys


def test_yaml_sets_only_what_it_selects_or_overrides_on_purpose() -> None:
    conf = resources.files("egac.conf")
    files = [f for f in conf.iterdir() if f.name.endswith(".yaml")]
    files += [f for d in conf.iterdir() if d.is_dir() and d.name not in ("experiment", "hydra")
              for f in d.iterdir() if f.name.endswith(".yaml")]
    assert len(files) >= 10
    for f in files:
        tree = yaml.safe_load(f.read_text()) or {}
        tree.pop("defaults", None)
        tree.pop("hydra", None)
        parent = Path(str(f)).parent.name
        group = parent if parent in ON_PURPOSE else f.name
        assert _leaf_keys(tree) <= ON_PURPOSE.get(group, set()), f"{parent}/{f.name}"


def test_compose_works_inside_an_initialised_hydra_and_leaves_it_as_it_was() -> None:
    """A notebook or app that initialised Hydra for its own config dir keeps it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    assert compose_config(["+algo=sac", "seed=4"]).seed == 4  # none initialised
    assert not GlobalHydra.instance().is_initialized()
    with initialize_config_module("egac.conf", version_base="1.3"):
        outer = GlobalHydra.instance().hydra
        assert compose(["+algo=egac"]).algo.name == "egac"
        assert GlobalHydra.instance().hydra is outer
        assert hydra_compose("config", overrides=["+algo=ddpg"]).algo.name == "ddpg"
    assert list(compose(["checkpoints=[a.pt]"], "evaluate").checkpoints) == ["a.pt"]


def test_paper_defaults() -> None:
    typed = validate(make())
    assert typed.train.total_steps == 20_000  # N, setting 3
    assert typed.env.num_envs == 1
    assert typed.train.updates_per_step == 1.0
    assert typed.resume is None


@pytest.mark.parametrize(("group", "choice", "key", "value"), [
    ("target", "spiral", "kind", "spiral"),
    ("target", "planar_arc", "kind", "planar_arc"),
    ("target", "static", "kind", "static"),
    ("target", "drift", "kind", "drift"),
    ("disturbance", "base_sway", "kind", "base_sway"),
    ("disturbance", "none", "kind", "none"),
    ("env", "default", "kind", "ara"),
    ("env", "gym", "kind", "gym"),
])
def test_groups_select_their_kind(group: str, choice: str, key: str, value: str) -> None:
    typed = validate(make(f"{group}={choice}"))
    assert getattr(getattr(typed, group), key) == value


def test_train_without_algo_says_how_to_choose() -> None:
    with pytest.raises(ConfigError) as e:
        validate(make(algo=None))
    msg = str(e.value)
    assert msg.startswith("algo:")
    assert "+algo=" in msg
    for name in ALGOS:
        assert name in msg


@pytest.mark.parametrize(("override", "key"), [
    ("algo.lr_actor=fast", "algo.lr_actor"),
    ("algo.batch_size=1.5", "algo.batch_size"),
    ("train.total_steps=many", "train.total_steps"),
    ("env.num_envs=[1]", "env.num_envs"),
    ("seed=abc", "seed"),
])
def test_wrong_type_fails_naming_the_key(override: str, key: str) -> None:
    with pytest.raises(ConfigCompositionException) as e:
        make(override)
    assert re.search(rf"full_key: {re.escape(key)}\b", error_text(e.value))


def test_unknown_key_fails_naming_it() -> None:
    with pytest.raises(ConfigCompositionException) as e:
        make("train.totl_steps=5")
    assert "totl_steps" in error_text(e.value)


def test_unknown_algo_key_fails_in_validate_naming_it() -> None:
    """``algo`` is an open node (a sweep's shared ``algo.*`` overrides need it), so a typo
    there gets past Hydra; validate names it."""
    with pytest.raises(ConfigError, match=r"^algo\.lr_acter: unknown key"):
        validate(make("algo.lr_acter=0.1"))


def test_added_unknown_key_fails_in_validate() -> None:
    """``+key=`` gets past Hydra into a typed node; validate must not drop it silently."""
    with pytest.raises(ConfigError, match=r"^algo\.lr_acter: unknown key"):
        validate(make("+algo.lr_acter=0.1"))


@pytest.mark.parametrize(("overrides", "key"), [
    (["algo.lr_actor=-0.001"], "algo.lr_actor"),
    (["algo.lr_critic=0"], "algo.lr_critic"),
    (["algo.gamma=1.5"], "algo.gamma"),
    (["algo.gamma=-0.1"], "algo.gamma"),
    (["algo.tau=0"], "algo.tau"),
    (["algo.dropout=1.0"], "algo.dropout"),
    (["algo.batch_size=500", "algo.buffer_size=400", "algo.learning_starts=400"],
     r"algo\.(batch|buffer)_size"),
    (["algo.learning_starts=20000"], "algo.learning_starts"),
    (["train.total_steps=0"], "train.total_steps"),
    (["train.updates_per_step=0"], "train.updates_per_step"),
    (["train.log_interval=0"], "train.log_interval"),
    (["train.checkpoint_interval=-1"], "train.checkpoint_interval"),
    (["env.num_envs=0"], "env.num_envs"),
    (["env.max_episode_steps=0"], "env.max_episode_steps"),
    (["target.kind=wobble"], "target.kind"),
    (["disturbance.kind=storm"], "disturbance.kind"),
    (["seed=-1"], "seed"),
    (["threads=-2"], "threads"),
    (["device=gpu"], "device"),
])
def test_out_of_range_value_fails_naming_the_key(overrides: list[str], key: str) -> None:
    with pytest.raises(ConfigError) as e:
        validate(make(*overrides))
    assert re.match(rf"{key}: ", str(e.value)), str(e.value)


@pytest.mark.parametrize("name", sorted(ALGOS))
def test_out_of_range_checks_cover_every_algo(name: str) -> None:
    with pytest.raises(ConfigError, match=r"^algo\.gamma: "):
        validate(make("algo.gamma=2", algo=name))


@pytest.mark.parametrize(("part", "message"), [
    (TrainConfig(total_steps=0), r"^train\.total_steps: must be >= 1, got 0$"),
    (EnvConfig(substeps=0), r"^env\.substeps: must be >= 1$"),
    (EnvConfig(dynamics=DynamicsConfig(m2=0.0)), r"^env\.dynamics\.m2: must be > 0, got 0\.0$"),
    (TargetConfig(kind="wobble"), r"^target\.kind: must be one of "),
    (DisturbanceConfig(kind="storm"), r"^disturbance\.kind: must be 'none' or 'base_sway'"),
])
def test_each_config_part_raises_config_error_itself(part: object, message: str) -> None:
    """Built without Hydra (a script, a test), a part's ``validate`` raises the same
    ConfigError the CLI reports, not a bare ValueError that validate() re-wraps."""
    with pytest.raises(ConfigError, match=message):
        part.validate()  # type: ignore[attr-defined]


def test_resolve_device_cpu_and_auto(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")


@pytest.mark.parametrize("spec", ["cuda", "cuda:1"])
def test_cuda_without_a_gpu_is_a_clear_error(monkeypatch: pytest.MonkeyPatch,
                                             spec: str) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"^device: .*device=cpu"):
        resolve_device(spec)


def test_cuda_index_beyond_the_visible_devices(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(ConfigError, match=r"^device: 'cuda:3'.*only 1 CUDA device"):
        resolve_device("cuda:3")
    assert resolve_device("cuda:0") == torch.device("cuda:0")


def test_resolve_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_threads(3) == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert resolve_threads(0) == 2
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert resolve_threads(0) >= 1


def test_schema_classes_pickle_by_reference() -> None:
    """Launchers (joblib, submitit) pickle the composed config, schema types included."""
    import pickle

    cfg = make()
    again = pickle.loads(pickle.dumps(cfg))
    assert OmegaConf.get_type(again.algo) is OmegaConf.get_type(cfg.algo)
    assert OmegaConf.get_type(cfg.algo).__module__ == config_mod.__name__


# ------------------------------------------------- non-finite and impossible values (issue 14)
def float_leaves(node: Any, prefix: str = "") -> list[tuple[str, int | None]]:
    """``(dotted key, list index or None)`` of every float value of a composed config: the
    keys a NaN or an infinity can be put into."""
    out: list[tuple[str, int | None]] = []
    for key in node:
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if OmegaConf.is_missing(node, key):
            continue
        child = node[key]
        if isinstance(child, DictConfig):
            out += float_leaves(child, dotted)
        elif isinstance(child, ListConfig):
            out += [(dotted, i) for i, v in enumerate(child) if isinstance(v, float)]
        elif isinstance(child, float):
            out.append((dotted, None))
    return out


FLOAT_KEYS = {name: float_leaves(make(algo=name)) for name in sorted(ALGOS)}


def test_every_config_part_has_float_keys_to_fuzz() -> None:
    keys = {k for leaves in FLOAT_KEYS.values() for k, _ in leaves}
    for key in ("train.updates_per_step", "env.dynamics.m2", "env.servo.torque_limit",
                "target.center", "disturbance.frequency", "algo.gamma",
                "algo.encourager.theta_e", "algo.ent_coef_init", "algo.target_noise_clip"):
        assert key in keys


@settings(max_examples=60, deadline=None)
@given(data=st.data(), bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_any_non_finite_float_fails_naming_its_key(data: st.DataObject, bad: float) -> None:
    name = data.draw(st.sampled_from(sorted(ALGOS)))
    key, index = data.draw(st.sampled_from(FLOAT_KEYS[name]))
    cfg = make(algo=name)
    if index is None:
        OmegaConf.update(cfg, key, bad)
    else:
        OmegaConf.select(cfg, key)[index] = bad
    with pytest.raises(ConfigError) as e:
        validate(cfg)
    assert str(e.value).startswith(f"{key}: must be finite"), str(e.value)


@pytest.mark.parametrize(("overrides", "message"), [
    (["train.updates_per_step=inf"], r"^train\.updates_per_step: must be finite, got inf$"),
    (["target.speed=inf"], r"^target\.speed: must be finite, got inf$"),
    (["target=spiral", "target.center=[nan,0,0]"], r"^target\.center: must be finite"),
    (["algo.encourager.theta_e=[0.5,inf]"], r"^algo\.encourager\.theta_e: must be finite"),
    (["algo.encourager.theta_e=[inf,0]"], r"^algo\.encourager\.theta_e: must be finite"),
])
def test_the_reported_non_finite_values_fail_naming_the_key(overrides: list[str],
                                                            message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        validate(make(*overrides, algo="egac"))


@pytest.mark.parametrize(("overrides", "key", "extent"), [
    (["target=spiral", "target.center=[1,0,0]"], "target.center", "0.940-1.062 m"),
    (["target=spiral", "target.pitch=0.3"], "target.pitch", "0.194-0.520 m"),
    (["target=planar_arc", "target.path_radius=0.3", "target.arc_angle=300"],
     "target.path_radius", "0.200-0.390 m"),
])
def test_a_target_path_out_of_reach_is_refused_stating_the_reach(
        overrides: list[str], key: str, extent: str) -> None:
    with pytest.raises(ConfigError) as e:
        validate(make(*overrides))
    msg = str(e.value)
    assert msg.startswith(f"{key}: the ") and extent in msg, msg
    assert "the arm reaches only 0.05-0.35 m" in msg


@pytest.mark.parametrize("target", ["spiral", "planar_arc"])
def test_the_experiment_paths_lie_in_the_workspace(target: str) -> None:
    near, far = path_distance_range(compose_config([f"target={target}", "+algo=ddpg"]).target)
    assert near > 0.05 and far < 0.35


@pytest.mark.parametrize(("overrides", "message"), [
    (["target.speed=5"], r"^target\.speed: must be <= env\.action_bound / env\.control_dt"),
    (["disturbance=base_sway", "disturbance.frequency=[0.7,20]"],
     r"^disturbance\.frequency: must be below 1 / \(2 env\.control_dt\) = 10 Hz"),
    (["train.updates_per_step=5000"], r"^train\.updates_per_step: must be <= 1000"),
    (["algo.lr_actor=3"], r"^algo\.lr_actor: must be <= 1"),
    (["target.azimuth_range=[-200,0]"], r"^target\.azimuth_range: must lie within"),
    (["target.arc_angle=400"], r"^target\.arc_angle: must be in \[0, 360\]"),
    (["target.radius_range=[0.1]"], r"^target\.radius_range: must be \[lo, hi\]"),
    (["env.dynamics.r2=0.3"], r"^env\.dynamics\.r2: must be <= the link length 0\.2 m"),
    (["env.success_threshold=1"], r"^env\.success_threshold: must be < 0\.7"),
])
def test_impossible_values_fail_naming_the_key(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        validate(make(*overrides))


@pytest.mark.parametrize(("overrides", "fix"), [
    (["env.substeps=1"], "use env.substeps >= 2"),           # h = 50 ms: ωh = 1.5
    (["env.servo.omega=400"], "use env.substeps >= 25"),     # stiff servo at h = 5 ms
    (["env.servo.omega=200", "env.control_dt=0.1"], "use env.substeps >= "),
])
def test_an_unstable_servo_integration_is_refused_with_the_substeps_that_fix_it(
        overrides: list[str], fix: str) -> None:
    with pytest.raises(ConfigError, match=r"^env\.substeps: the servo's integration diverges") as e:
        compose_config(["+algo=ddpg", *overrides])
    assert fix in str(e.value)
    n = int(str(e.value).rsplit(">= ", 1)[1])
    # The suggested sub-steps pass, one fewer does not.
    compose_config(["+algo=ddpg", *overrides, f"env.substeps={n}"])
    with pytest.raises(ConfigError):
        compose_config(["+algo=ddpg", *overrides, f"env.substeps={n - 1}"])


def test_servo_step_radius_matches_the_eigenvalues_of_the_step_matrix() -> None:
    from egac.sim.config import servo_step_radius

    for omega, zeta, h, integ in [(30, 1, 0.005, "semi_implicit_euler"), (30, 0.3, 0.05, "rk4"),
                                  (60, 2.0, 0.01, "semi_implicit_euler"), (30, 1, 0.1, "rk4")]:
        a = torch.tensor([[0.0, 1.0], [-omega**2, -2 * zeta * omega]], dtype=torch.float64)
        if integ == "rk4":
            ha = h * a
            m = torch.eye(2, dtype=torch.float64)
            term = torch.eye(2, dtype=torch.float64)
            for k in range(1, 5):
                term = term @ ha / k
                m = m + term
        else:  # q̇ ← q̇ + h q̈(q, q̇), then q ← q + h q̇
            m = torch.tensor([[1 - h * h * omega**2, h * (1 - 2 * zeta * omega * h)],
                              [-h * omega**2, 1 - 2 * zeta * omega * h]], dtype=torch.float64)
        expected = torch.linalg.eigvals(m).abs().max().item()
        # rel 1e-6: at ζ = 1 the two eigenvalues coincide and eigvals resolves them to ~√ε.
        assert servo_step_radius(omega, zeta, h, integ) == pytest.approx(expected, rel=1e-6)


def test_a_target_reachable_only_from_a_still_base_is_refused_under_base_sway() -> None:
    # 0.076-0.335 m from the shoulder: inside the 0.05-0.35 m shell, but a sway of up to
    # 2 × ‖(0.01, 0.01, 0.005)‖ = 0.03 m carries it out.
    path = ["target=spiral", "target.path_radius=0.13"]
    compose_config(["+algo=ddpg", *path])
    with pytest.raises(ConfigError, match=r"^target\.path_radius: .* the arm reaches only "
                       r"0\.08-0\.32 m with the base swaying up to 0\.030 m"):
        compose_config(["+algo=ddpg", *path, "disturbance=base_sway"])
    with pytest.raises(ConfigError, match=r"^target\.radius_range: must satisfy 0\.080 < lo"):
        compose_config(["+algo=ddpg", "disturbance=base_sway", "target.radius_range=[0.12,0.33]"])
    compose_config(["+algo=ddpg", "target=spiral", "disturbance=base_sway"])  # Exp. 1 fits


def test_every_config_folder_ships_in_the_wheel() -> None:
    """pyproject.toml lists each folder of conf/ as a package with its yaml files: one left
    out is missing from a wheel (and makes setuptools warn at install)."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    setup = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {"egac.conf" + "".join(f".{p}" for p in d.relative_to(root / "conf").parts)
               for d in [root / "conf", *(root / "conf").rglob("*")]
               if d.is_dir() and any(d.glob("*.yaml"))}
    assert folders <= set(setup["packages"]), folders - set(setup["packages"])
    assert folders <= set(setup["package-data"]), folders - set(setup["package-data"])
