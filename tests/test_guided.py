"""Guides composed with every learner (egac/algos/guided.py, ``guide=<name>``).

``+algo=egac`` is DDPG + the ``arc`` guide: it must compute, bit for bit, what Eg-ac
computed before the refactor (``tests/reference/egac_6d4fc21.pt``, recorded by
``tests/reference/record_egac.py`` on commit 6d4fc21; ``egac_6d4fc21.amd.pt`` on an AMD
CPU, picked there by :func:`conftest.reference_file`). The population part
holds bit for bit only where :data:`conftest.BIT_EQUAL_PATHS` (:data:`POPULATION_RTOL`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import torch
from conftest import BIT_EQUAL_PATHS, load_benchmark, load_file, reference_file

from egac.algos.ddpg import DDPG
from egac.algos.guide import Encourager, EncouragerConfig
from egac.algos.guided import GuideConfig, Guided, JSRLConfig, JSRLGuide
from egac.algos.sac import SAC
from egac.algos.td3 import TD3
from egac.checks import ConfigError
from egac.compose import compose, compose_config
from egac.config import make_learner
from egac.sim.config import EnvConfig
from egac.sim.env import ARAEnv
from egac.trainer import Trainer, float_tensors

HERE = Path(__file__).resolve().parent / "reference"
pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


rec = load_file(HERE / "record_egac.py", "reference_record_egac")
REF = torch.load(reference_file(HERE / "egac_6d4fc21.pt"), weights_only=True)


def _same(got: Any, want: Any, where: str = "") -> None:
    """Bit for bit: equal tensors (NaN where NaN), equal structure."""
    if isinstance(want, torch.Tensor):
        assert got.dtype == want.dtype and got.shape == want.shape, where
        assert torch.equal(got.isnan(), want.isnan()), where
        assert torch.equal(got.nan_to_num(0.0), want.nan_to_num(0.0)), where
    elif isinstance(want, dict):
        assert got.keys() == want.keys(), where
        for k in want:
            _same(got[k], want[k], f"{where}.{k}")
    else:
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _same(g, w, f"{where}[{i}]")


# ---------------------------------------------------------- Eg-ac as it was, bit for bit
@pytest.mark.parametrize("run", sorted(rec.RUNS))
def test_egac_training_runs_are_bit_for_bit_the_recorded_ones(run: str) -> None:
    _same(rec.record_train(rec.RUNS[run]), REF["train"][run], run)


POPULATION_RTOL = 5e-2
"""Without :data:`~conftest.BIT_EQUAL_PATHS` (an AMD CPU): the recorded population's
gradients came from autograd, today's are written out (egac/population/backprop.py), equal
to rounding there but not bit for bit, and the 600 steps of the recorded run grow that
rounding into episode returns up to 2.2% apart (measured 2026-12-17, AMD EPYC Zen 1) and
final Adam moments that no longer compare. There the members' episodes are held to the
same lengths and returns within this relative tolerance, and the bit-for-bit check is the
ddpg + arc population against the live Eg-ac one (below)."""


@pytest.fixture(scope="module")
def egac_population() -> list[dict[str, Any]]:
    return rec.record_population()


def test_egac_population_is_bit_for_bit_the_recorded_one(
        egac_population: list[dict[str, Any]]) -> None:
    if BIT_EQUAL_PATHS:
        _same(egac_population, REF["population"], "population")
        return
    for k, (got, want) in enumerate(zip(egac_population, REF["population"], strict=True)):
        assert torch.equal(got["episode_length"], want["episode_length"]), k
        torch.testing.assert_close(got["episode_return"], want["episode_return"],
                                   rtol=POPULATION_RTOL, atol=1e-3, msg=f"member {k}")


def test_a_ddpg_guide_arc_population_is_the_egac_one(
        monkeypatch: pytest.MonkeyPatch, egac_population: list[dict[str, Any]]) -> None:
    # The Eg-ac population, with every member composed as +algo=ddpg guide=arc: the same
    # code, so bit for bit on any CPU; against the recording where that is bit for bit too.
    def as_ddpg(overrides: list[str]) -> Any:
        return compose_config(["+algo=ddpg", "guide=arc",
                               *(o for o in overrides if o != "+algo=egac")])

    monkeypatch.setattr(rec, "compose_config", as_ddpg)
    got = rec.record_population()
    _same(got, egac_population, "population")
    if BIT_EQUAL_PATHS:
        _same(got, REF["population"], "population")


def test_egac_updates_and_acts_are_bit_for_bit_the_recorded_ones() -> None:
    mod = rec._record_module()
    _same(mod.record_updates("egac"), REF["updates"], "updates")
    _same(mod.record_acts("egac"), REF["acts"], "acts")


def _train(overrides: list[str], tmp: Path) -> tuple[pd.DataFrame, dict[str, torch.Tensor],
                                                      Trainer]:
    cfg = compose_config(overrides)
    trainer = Trainer(cfg, tmp)
    trainer.train()
    return (pd.read_csv(tmp / "episodes.csv"),
            dict(float_tensors(trainer.learner.state_dict())), trainer)


def test_ddpg_guide_arc_trains_exactly_as_egac(tmp_path: Path) -> None:
    common = [*rec.BASE, *rec.RUNS["hard"], "train.final_eval_episodes=0"]
    eg, eg_state, _ = _train(["+algo=egac", *common], tmp_path / "egac")
    dd, dd_state, _ = _train(["+algo=ddpg", "guide=arc", *common], tmp_path / "ddpg")
    assert eg["return"].tolist() == dd["return"].tolist()
    assert eg_state.keys() == dd_state.keys()
    for k, v in eg_state.items():
        assert torch.equal(dd_state[k], v), k


# ------------------------------------------------------------------ guides that are off
LEARNERS = ("ddpg", "td3", "sac")
SHORT = [*rec.BASE, "train.total_steps=300", "train.final_eval_episodes=0",
         "train.checkpoint_interval=0", "seed=4"]
OFF = {"arc_cap_0": ["guide=arc", "algo.arc.eta_cap=0.0"],
       "jsrl_h_0": ["guide=jsrl", "algo.jsrl.h0=0"],
       "demos_none": ["guide=demos", "algo.demos.steps=0"]}


@pytest.fixture(scope="module")
def base_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("base")
    return {algo: _train([f"+algo={algo}", *SHORT], root / algo) for algo in LEARNERS}


@pytest.mark.parametrize("off", sorted(OFF))
@pytest.mark.parametrize("algo", LEARNERS)
def test_a_guide_that_is_off_trains_bit_for_bit_as_its_base_learner(
        algo: str, off: str, base_runs: dict[str, Any], tmp_path: Path) -> None:
    episodes, state, trainer = _train([f"+algo={algo}", *SHORT, *OFF[off]], tmp_path)
    assert isinstance(trainer.learner, Guided)
    want_episodes, want_state, _ = base_runs[algo]
    pd.testing.assert_frame_equal(episodes.drop(columns="wall_time"),
                                  want_episodes.drop(columns="wall_time"))
    base_state = {k.removeprefix(f".{algo}"): v for k, v in state.items()
                  if k.startswith(f".{algo}.")}
    assert base_state.keys() == want_state.keys()
    for k, v in want_state.items():
        assert torch.equal(base_state[k], v), k


# ------------------------------------------------------------------------------ residual
def _obs(n: int = 16, seed: int = 0) -> torch.Tensor:
    return ARAEnv(EnvConfig(num_envs=n), seed=seed).reset()


@pytest.mark.parametrize("algo", LEARNERS)
def test_residual_at_initialisation_acts_as_the_encourager(algo: str) -> None:
    cfg = compose_config([f"+algo={algo}", *rec.BASE, "guide=residual", "algo.noise_scale=0"]
                         if algo != "sac" else [f"+algo={algo}", *rec.BASE, "guide=residual"])
    learner = make_learner(cfg.algo, 9, 3, 0.05, "cpu", 0)
    enc = Encourager(EncouragerConfig(), 0.05)
    env = ARAEnv(EnvConfig(num_envs=16), seed=1)
    obs = env.reset()
    for step in range(5):
        a = learner.act(obs, step, explore=False)
        assert torch.equal(a, enc(obs)), step  # r(s) = 0: the encourager's action exactly
        obs = env.step(a).obs
    if algo != "sac":  # no exploration noise: the exploring action is the encourager's too
        enc2 = Encourager(EncouragerConfig(), 0.05)
        obs = _obs()
        assert torch.equal(learner.act(obs, 0), enc2(obs))
        assert torch.equal(learner.stored_action(obs[:, :3]), torch.zeros(16, 3))


def test_residual_stores_the_residual_and_executes_encourager_plus_residual() -> None:
    cfg = compose_config(["+algo=sac", *rec.BASE, "guide=residual"])
    learner = make_learner(cfg.algo, 9, 3, 0.05, "cpu", 0)
    enc = Encourager(EncouragerConfig(), 0.05)
    obs = _obs()
    a = learner.act(obs, 0)
    r = learner.stored_action(a)
    assert r.abs().max() > 0  # SAC explores around its zero mean
    assert torch.equal(a, (enc(obs) + r).clamp(-0.05, 0.05))


# ---------------------------------------------------------------------------------- jsrl
def test_jsrl_horizon_follows_its_curriculum_on_scripted_returns() -> None:
    base = DDPG(9, 3, 0.05, rec_cfg())
    g = JSRLGuide(base, Encourager(EncouragerConfig(), 0.05),
                  JSRLConfig(h0=8, stages=4, window=2, tolerance=0.1))
    done = torch.tensor([True, True])
    horizons = []
    # Two envs end an episode each step: the window (2) fills at every step. Returns per
    # step: the first window sets best = -10 and advances; -12 is worse than -10 by more
    # than 10%; -10.5 is within 10% of the best; -5 is a new best; the curriculum ends at
    # h = 0 and stays there.
    for r in ([-10, -10], [-12, -12], [-10.5, -10.5], [-5, -5], [-6, -6], [-1, -1],
              [-1, -1]):
        g.observe_reward(torch.tensor(r, dtype=torch.float32))
        g.on_episode_end(done)
        horizons.append(int(g.horizon()))
    assert horizons == [6, 6, 4, 2, 2, 0, 0]
    assert g.best.item() == -1.0


def test_jsrl_lets_the_encourager_act_for_the_first_h_steps_of_each_episode() -> None:
    base = DDPG(9, 3, 0.05, rec_cfg())
    g = JSRLGuide(base, Encourager(EncouragerConfig(), 0.05),
                  JSRLConfig(h0=2, stages=1, window=100))
    enc = Encourager(EncouragerConfig(), 0.05)
    obs = _obs(n=3)
    for t, done in enumerate([[False, True, False], [False, False, False],
                              [False, False, False]]):
        a, a_e = g.act(obs, 0, True), enc(obs)
        guided = (a == a_e).all(-1)
        # Steps into each episode: [0, 0, 0], [1, 0, 1] (env 1 restarted), [2, 1, 2]:
        # with h = 2 the learner takes over in envs 0 and 2 at the third step.
        want = {0: [True] * 3, 1: [True] * 3, 2: [False, True, False]}[t]
        assert guided.tolist() == want, t
        d = torch.tensor(done)
        g.observe_reward(torch.zeros(3))
        g.on_episode_end(d)
        enc.reset(d)


def rec_cfg() -> Any:
    from egac.algos.ddpg import DDPGConfig
    return DDPGConfig(actor_hidden=[8], critic_state_hidden=[8], critic_action_hidden=[8],
                      critic_joint_hidden=[8], batch_size=8, learning_starts=8,
                      compile=False)


# --------------------------------------------------------------------------------- demos
def test_demos_fill_exactly_the_configured_number_of_encourager_transitions(
        tmp_path: Path) -> None:
    cfg = compose_config(["+algo=td3", *rec.BASE, "env.num_envs=3", "guide=demos",
                          "algo.demos.steps=10", "algo.learning_starts=32",
                          "train.total_steps=60", "train.final_eval_episodes=0"])
    trainer = Trainer(cfg, tmp_path)
    trainer.train()
    buf = trainer.buffer
    assert int(trainer.learner.guide.demo_transitions) == 10
    # Recompute the encourager on the stored observations: rows are (step, env) in order.
    enc = Encourager(EncouragerConfig(), 0.05)
    obs = buf.obs[:12].reshape(4, 3, 9)
    expect = torch.stack([enc(o) for o in obs]).reshape(12, 3)
    same = (buf.action[:12] == expect).all(-1)
    assert same[:10].all() and not same[10:].any()
    # Updates start once the buffer holds max(learning_starts, demos.steps) = 32: from
    # the 11th of 20 iterations (33 transitions) on, 3 updates each.
    assert trainer.updates == (20 - 11 + 1) * 3


def test_demos_hold_updates_back_until_all_are_in(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=ddpg", *rec.BASE, "guide=demos", "algo.demos.steps=100",
                          "algo.learning_starts=32", "train.total_steps=120",
                          "train.final_eval_episodes=0"])
    trainer = Trainer(cfg, tmp_path)
    trainer.train()
    assert trainer.learner.learning_starts == 100
    assert trainer.updates == (60 - 50 + 1) * 2  # from the 50th of 60 iterations on


# ----------------------------------------------------------------- every guide × learner
GUIDES = ("arc", "residual", "jsrl", "demos")
TRAINS = [*rec.BASE, "train.total_steps=240", "train.final_eval_episodes=2",
          "algo.arc.cutoff_step=150", "algo.jsrl.h0=40", "algo.jsrl.window=2",
          "algo.demos.steps=100"]


@pytest.mark.parametrize("algo", LEARNERS)
@pytest.mark.parametrize("guide", GUIDES)
def test_every_guide_trains_every_learner(guide: str, algo: str, tmp_path: Path) -> None:
    own = [o for o in TRAINS if not o.startswith("algo.") or o.split(".")[1] not in
           {"arc", "jsrl", "demos"} - {guide}]
    episodes, state, trainer = _train([f"+algo={algo}", f"guide={guide}", *own], tmp_path)
    assert isinstance(trainer.learner, Guided) and guide == trainer.learner.guide.NAME
    assert len(episodes) > 0 and trainer.updates > 0
    assert all(torch.isfinite(v).all() for v in state.values())
    assert (tmp_path / "final_eval.csv").exists()


# ------------------------------------------------------------------------------- configs
def test_a_guide_composes_after_the_learner_with_its_keys_under_algo() -> None:
    cfg = compose_config(["+algo=sac", "guide=arc", "algo.arc.eta_cap=0.2"])
    assert cfg.algo.guide == "arc" and cfg.algo.arc.eta_cap == 0.2
    assert compose_config(["+algo=sac"]).algo.guide == "none"
    assert compose_config(["+algo=egac"]).algo.guide == "arc"
    assert compose_config(["+algo=egac", "guide=arc", "algo.arc.cutoff_step=10"]
                          ).algo.arc.cutoff_step == 10
    assert compose_config(["+algo=td3", "guide=jsrl", "algo.jsrl.h0=5"]).algo.jsrl.h0 == 5


@pytest.mark.parametrize(("args", "message"), [
    (["+algo=sac", "algo.arc.eta_cap=0.1"],
     "algo.arc.eta_cap: a key of guide=arc, but +algo=sac has no guide (guide=none); add "
     "guide=arc"),
    (["+algo=td3", "guide=jsrl", "algo.arc.cutoff_step=5"],
     "algo.arc.cutoff_step: a key of guide=arc, but +algo=td3 runs guide=jsrl"),
    (["+algo=ddpg", "algo.encourager.theta_e=[1.0,0.1]"],
     "algo.encourager.theta_e: a key of guide=arc|residual|jsrl|demos"),
    (["+algo=egac", "algo.jsrl.h0=3"], "algo.jsrl.h0: a key of guide=jsrl, but +algo=egac"),
    (["+algo=egac", "guide=jsrl"], "guide: +algo=egac is DDPG with the arc guide"),
    (["+algo=ddpg", "guide=arc", "env=gym"], "env: +algo=ddpg guide=arc trains on the ARA"),
    (["+algo=ddpg", "guide=jsrl", "algo.jsrl.window=1", "env.num_envs=2"],
     "algo.jsrl.window: must be >= env.num_envs (2)"),
    (["+algo=ddpg", "guide=demos", "algo.demos.steps=200000"], "algo.demos.steps: must be <="),
])
def test_a_guide_key_the_run_does_not_read_is_an_error_naming_it(
        args: list[str], message: str) -> None:
    with pytest.raises(ConfigError) as e:
        compose_config(args)
    assert str(e.value).startswith(message), str(e.value)


def test_the_guide_group_lists_its_options() -> None:
    from hydra.errors import MissingConfigException
    with pytest.raises(MissingConfigException):
        compose(["+algo=ddpg", "guide=dagger"])


def test_guide_none_builds_the_plain_learner() -> None:
    for algo, cls in (("ddpg", DDPG), ("td3", TD3), ("sac", SAC)):
        cfg = compose_config([f"+algo={algo}", *rec.BASE])
        assert type(make_learner(cfg.algo, 9, 3, 0.05, "cpu", 0)) is cls
    assert GuideConfig().guide == "none"


def test_every_composed_guide_is_a_population_member() -> None:
    # Each pair trains as its solo run inside a population: tests/test_population_guides.py.
    from egac.population.sweep import why_solo
    for algo in LEARNERS:
        for guide in GUIDES:
            assert why_solo(compose_config([f"+algo={algo}", f"guide={guide}"])) is None
    assert why_solo(compose_config(["+algo=egac"])) is None
    assert why_solo(compose_config(["+algo=sac", "guide=jsrl", "algo.dropout=0.1"])
                    ).startswith("algo.dropout=0.1")


# ---------------------------------------------------------------------- command line
def _cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "egac.train", *args], cwd=tmp_path,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True,
                          text=True, timeout=300)


def test_a_guide_key_without_its_guide_stops_the_cli_in_one_line(tmp_path: Path) -> None:
    proc = _cli(tmp_path, "+algo=sac", "algo.arc.eta_cap=0.1", f"hydra.run.dir={tmp_path}/r")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert "algo.arc.eta_cap: a key of guide=arc" in proc.stderr and "add guide=arc" in proc.stderr


def test_a_multirun_sweeps_learners_and_guides(tmp_path: Path) -> None:
    proc = _cli(tmp_path, "-m", "+algo=ddpg,sac", "guide=arc,none", "algo.arc.eta_cap=0.2",
                "+experiment=smoke", "train.final_eval_episodes=0", "hydra.sweep.dir=sweep")
    assert proc.returncode != 0  # eta_cap is a key of arc: the guide=none jobs refuse it
    proc = _cli(tmp_path, "-m", "+algo=ddpg,sac", "guide=arc,none", "+experiment=smoke",
                "train.final_eval_episodes=0", "hydra.sweep.dir=sweep2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    dirs = sorted(p.name for p in (tmp_path / "sweep2").iterdir() if (p / ".hydra").is_dir())
    rest = "train.final_eval_episodes=0"
    assert dirs == [f"+algo={a},+experiment=smoke,guide={g},{rest}"
                    for a in ("ddpg", "sac") for g in ("arc", "none")]
    for d in dirs:
        assert (tmp_path / "sweep2" / d / "episodes.csv").exists(), d


# ---------------------------------------------------------------------------- resume
@pytest.mark.parametrize(("algo", "guide"), [("td3", "jsrl"), ("sac", "arc"),
                                             ("ddpg", "demos"), ("sac", "residual")])
def test_a_guided_run_resumed_from_a_checkpoint_ends_as_the_uninterrupted_one(
        algo: str, guide: str, tmp_path: Path) -> None:
    args = [f"+algo={algo}", f"guide={guide}", *rec.BASE, "train.total_steps=240",
            "train.checkpoint_interval=120", "train.final_eval_episodes=0"]
    args += {"jsrl": ["algo.jsrl.h0=20", "algo.jsrl.window=2", "algo.jsrl.stages=2"],
             "arc": ["algo.arc.cutoff_step=180"], "demos": ["algo.demos.steps=100"],
             "residual": []}[guide]
    full, full_state, _ = _train(args, tmp_path / "full")
    ckpt = tmp_path / "full" / "checkpoints" / "step_000000120.pt"
    resumed, resumed_state, _ = _train([*args, f"resume={ckpt}"], tmp_path / "resumed")
    cols = [c for c in full.columns if c != "wall_time"]
    pd.testing.assert_frame_equal(full[full.step > 120][cols].reset_index(drop=True),
                                  resumed[cols].reset_index(drop=True))
    for k, v in full_state.items():
        assert torch.equal(resumed_state[k], v), k


def test_the_study_runs_one_multirun_per_guide_with_its_own_settings() -> None:
    study = load_benchmark("guided_rl")
    every = ",".join(f"{a}+{g}" for g in GUIDES_ALL for a in LEARNERS)
    cmds = study.main(["--smoke", "--dry-run", "--out", "/nonexistent", "--pairs", every]
                      )["commands"]
    assert [next(o for o in c if o.startswith("guide=")) for c in cmds] == [
        f"guide={g}" for g in GUIDES_ALL]
    demos = next(c for c in cmds if "guide=demos" in c)
    assert "algo.demos.steps=120" in demos and "+algo=ddpg,td3,sac" in demos
    assert not any("algo.demos" in o for c in cmds if "guide=demos" not in c for o in c)


GUIDES_ALL = ("none", *GUIDES)


@pytest.mark.parametrize("algo", LEARNERS)
def test_the_arc_actor_loss_goes_through_the_blend_on_every_learner(algo: str) -> None:
    def learner(cap: float) -> Any:
        cfg = compose_config([f"+algo={algo}", *rec.BASE, "guide=arc",
                              f"algo.arc.eta_cap={cap}", "algo.arc.cutoff_step=100"])
        return make_learner(cfg.algo, 9, 3, 0.05, "cpu", 0)

    mod = rec._record_module()
    on, off = learner(1.0), learner(0.0)
    assert on.base.action_transform.inputs(mod.batch(0), 10) is not None
    assert on.base.action_transform.inputs(mod.batch(0), 100) is None  # past the cutoff
    got = [(on.update(mod.batch(i), 10), off.update(mod.batch(i), 10)) for i in range(2)]
    # The first critic step comes before any actor step: the blend is not in it.
    assert torch.equal(got[0][0]["critic_loss"], got[0][1]["critic_loss"])
    # The actor loss (TD3's actor steps on the second update) scores the blended action.
    assert not torch.equal(got[1][0]["actor_loss"], got[1][1]["actor_loss"])
