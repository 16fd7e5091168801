"""Population training (egac/population/): K members in one process, each exactly its solo
run. Tiny networks, uncompiled updates, short runs."""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import BIT_EQUAL_PATHS
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch import Tensor

from egac.buffer import Batch, ReplayBuffer
from egac.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from egac.checks import ConfigError
from egac.compose import compose_config
from egac.config import ALGOS
from egac.evaluate import load_policy
from egac.population.buffer import StackedReplayBuffer
from egac.population.env import make_population_env, members
from egac.population.learner import PopulationLearner
from egac.population.trainer import PopulationTrainer, resume_checkpoints, train_population
from egac.sim.config import EnvConfig
from egac.sim.env import ARAEnv
from egac.trainer import NonFiniteError, Trainer, float_tensors, make_learner

pytestmark = pytest.mark.usefixtures("one_thread")

SEEDS = (3, 11, 0, 7)


def test_member_envs_replay_their_solo_env_bit_for_bit() -> None:
    cfg = compose_config(["+algo=ddpg", "device=cpu", "env.num_envs=3",
                          "env.max_episode_steps=15"])
    cfgs = [dataclasses.replace(cfg, seed=s) for s in SEEDS]
    pop = make_population_env(cfgs, torch.device("cpu"))
    solos = [ARAEnv(cfg.env, cfg.target, cfg.disturbance, seed=s) for s in SEEDS]
    gen = torch.Generator().manual_seed(0)
    obs = members(pop.reset(), len(SEEDS))
    for k, solo in enumerate(solos):
        torch.testing.assert_close(obs[k], solo.reset(), rtol=0, atol=0)
    ends = 0
    for _ in range(200):
        a = 0.05 * (2 * torch.rand(len(SEEDS), 3, 3, generator=gen) - 1)
        out = pop.step(a.reshape(-1, 3))
        ends += int(out.truncated.sum() + out.terminated.sum())
        for k, solo in enumerate(solos):
            s = solo.step(a[k])
            for name in ("obs", "reward", "final_obs", "terminated", "truncated"):
                torch.testing.assert_close(members(getattr(out, name), len(SEEDS))[k],
                                           getattr(s, name), rtol=0, atol=0, msg=name)
    assert ends >= 4 * len(SEEDS) * 3  # resets happened, with each member's seeds


def test_per_env_seeds_must_match_num_envs() -> None:
    with pytest.raises(ValueError, match="seeds: expected 4 ints"):
        ARAEnv(EnvConfig(num_envs=4), seeds=[1, 2])


def test_stacked_buffer_samples_what_each_solo_buffer_samples() -> None:
    seeds = [5, 9, 2]
    stacked = StackedReplayBuffer(10, 9, 3, "cpu", seeds)
    solos = [ReplayBuffer(10, 9, 3, "cpu", s) for s in seeds]
    gen = torch.Generator().manual_seed(1)
    for _ in range(6):  # 12 rows into 10: the buffer wraps
        obs, nxt = torch.randn(3, 2, 9, generator=gen), torch.randn(3, 2, 9, generator=gen)
        act, rew = torch.randn(3, 2, 3, generator=gen), torch.randn(3, 2, generator=gen)
        term = torch.rand(3, 2, generator=gen) < 0.3
        stacked.add(obs, act, rew, nxt, term)
        for k, solo in enumerate(solos):
            solo.add(obs[k], act[k], rew[k], nxt[k], term[k])
        batch = stacked.sample(2)
        for k, solo in enumerate(solos):
            want = solo.sample(2)
            for f in dataclasses.fields(want):
                torch.testing.assert_close(getattr(batch, f.name)[k], getattr(want, f.name),
                                           rtol=0, atol=0)
    sd = stacked.member_state_dict(1)
    fresh = ReplayBuffer(10, 9, 3, "cpu", 0)
    fresh.load_state_dict(sd)
    torch.testing.assert_close(fresh.sample(4).obs, solos[1].sample(4).obs, rtol=0, atol=0)


# ---------------------------------------------------------------------------- training
TINY = ["device=cpu", "train.progress_bar=false", "train.total_steps=300",
        "train.log_interval=50", "train.checkpoint_interval=0", "env.max_episode_steps=40",
        "env.num_envs=2", "algo.actor_hidden=[32,32,32]", "algo.critic_state_hidden=[32]",
        "algo.critic_action_hidden=[32]", "algo.critic_joint_hidden=[32]",
        "algo.batch_size=32", "algo.learning_starts=64", "algo.buffer_size=1000",
        "algo.compile=false", "train.final_eval_episodes=8"]


def _episodes(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "episodes.csv")


def _scalars(run_dir: Path) -> dict[str, dict[int, float]]:
    ea = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    ea.Reload()
    return {tag: {e.step: e.value for e in ea.Scalars(tag)} for tag in ea.Tags()["scalars"]}


def _final_learner(run_dir: Path) -> dict:
    return load_checkpoint(run_dir)["state"]["learner"]


def _assert_same_run(got: Path, want: Path, param_atol: float = 5e-3,
                     final_eval: bool = True, eval_rtol: float = 2e-3) -> None:
    """Episodes (return, length) and final learner state equal to rounding: the parameter
    tolerance of tests/test_reference.py's training test. Inside K > 1 the products are
    batched (other blocking, ~1e-8 per update) and a few hundred updates of acting on
    the result grow that to ~5e-4 of a late return (a population of one is bit-equal);
    Adam turns rounding on near-zero gradients into whole ±lr steps, so the parameters
    then drift by some tens of lr (``param_atol``). The update itself is pinned tightly
    by test_stacked_update_is_each_members_solo_update. With ``final_eval``, the
    ``final_eval.csv`` too (:func:`_assert_same_final_eval`, relative tolerance
    ``eval_rtol``)."""
    a, b = _episodes(got), _episodes(want)
    assert len(a) == len(b) > 0
    assert (a["length"].to_numpy() == b["length"].to_numpy()).all()
    np.testing.assert_allclose(a["return"], b["return"], rtol=2e-3, atol=1e-4)
    flat_a = dict(float_tensors(_final_learner(got)))
    flat_b = dict(float_tensors(_final_learner(want)))
    assert flat_a.keys() == flat_b.keys()
    worst = max(((flat_a[n] - t).abs().max().item(), n) for n, t in flat_b.items())
    assert worst[0] <= param_atol, f"{worst[1]} differs by {worst[0]:.2e}"
    if final_eval:
        _assert_same_final_eval(got, want, eval_rtol)


def _assert_same_final_eval(got: Path, want: Path, rtol: float = 2e-3) -> None:
    """The member's final evaluation is its solo run's: same table, numbers to rounding."""
    a, b = pd.read_csv(got / "final_eval.csv"), pd.read_csv(want / "final_eval.csv")
    assert list(a.columns) == list(b.columns) and len(a) == len(b) == 3
    for col in a.columns:
        if not pd.api.types.is_numeric_dtype(b[col]):
            assert list(a[col]) == list(b[col])
        else:
            np.testing.assert_allclose(a[col], b[col], rtol=rtol, atol=1e-4, err_msg=col)


def _solo(cfg, run_dir: Path) -> Path:
    Trainer(cfg, run_dir).train()
    return run_dir


ALONE: dict[str, float] = ({"param_atol": 0.0} if BIT_EQUAL_PATHS
                           else {"param_atol": 5e-3, "eval_rtol": 2e-2})
""":func:`_assert_same_run`'s tolerances for a SAC, TD3 or guided population of one
against its solo run: bit for bit on the Xeon; on the AMD CPUs the batched products over a
member axis of one and the solo ones differ in the last bits (measured 2026-12-17 on an
EPYC Zen 1: SAC's final parameters by 6e-7; the same on a Zen 4), so there such a
population of one is held to the DDPG one's tolerances."""


def test_population_of_one_is_the_solo_run(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY, "seed=4"])
    (result,) = train_population([cfg], [tmp_path / "pop"])
    assert result.last_checkpoint is not None and result.episodes > 0
    # On the AMD CPUs the final evaluation's error came out 1% apart (0.2171 against
    # 0.2149 m), within what a member of K > 1 is allowed.
    _assert_same_run(tmp_path / "pop", _solo(cfg, tmp_path / "solo"),
                     eval_rtol=ALONE.get("eval_rtol", 2e-3))


@pytest.mark.parametrize("impl", ["vmap", "bmm"])
def test_stacked_update_is_each_members_solo_update(impl: str) -> None:
    cfgs = [compose_config(["+algo=egac", *TINY, *m]) for m in EGAC_MEMBERS]
    cfgs[2].algo.arc.cutoff_step = 2  # the guide switches off for one member mid-way
    pop = PopulationLearner(cfgs, 9, 3, 0.05, torch.device("cpu"), impl)
    solos = [ALGOS["egac"].learner(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    gen = torch.Generator().manual_seed(0)
    for step in range(4):
        obs = 0.1 * torch.randn(4, 32, 9, generator=gen)
        batch = Batch(obs, 0.05 * torch.rand(4, 32, 3, generator=gen),
                      -torch.rand(4, 32, generator=gen),
                      obs + 0.01 * torch.randn(4, 32, 9, generator=gen),
                      (torch.rand(4, 32, generator=gen) < 0.1).float())
        got = pop.update(batch, step)
        for k, solo in enumerate(solos):
            want = solo.update(Batch(*(getattr(batch, f.name)[k]
                                       for f in dataclasses.fields(batch))), step)
            for name, v in want.items():
                torch.testing.assert_close(got[name][k], v, rtol=1e-5, atol=1e-6)
    for k, solo in enumerate(solos):
        got_sd = dict(float_tensors(pop.member_state_dict(k)))
        for name, t in float_tensors(solo.state_dict()):
            torch.testing.assert_close(got_sd[name], t, rtol=0, atol=1e-6, msg=name)


EGAC_MEMBERS = [["seed=1"], ["seed=2", "algo.lr_actor=3e-3", "algo.arc.eta_cap=0.1"],
                ["seed=3", "algo.arc.cutoff_step=100", "algo.lr_critic=2e-3"],
                ["seed=2", "algo.arc.eta_cap=0.5", "algo.encourager.theta_e=[0.3,0.1]"]]


@pytest.fixture(scope="module")
def egac_population(tmp_path_factory: pytest.TempPathFactory) -> tuple[list, list[Path]]:
    root = tmp_path_factory.mktemp("egac_pop")
    cfgs = [compose_config(["+algo=egac", *TINY, *m]) for m in EGAC_MEMBERS]
    dirs = [root / f"m{k}" for k in range(len(cfgs))]
    train_population(cfgs, dirs)
    return cfgs, dirs


@pytest.mark.parametrize("k", [1, 3])
def test_member_inside_four_is_the_member_alone(egac_population, tmp_path: Path,
                                                k: int) -> None:
    cfgs, dirs = egac_population
    # Parameters that may drift by 0.15 (the batched products' and the fused Adam's
    # rounding, grown over 300 steps) give a final evaluation equal to ~1%, not 0.2%.
    _assert_same_run(dirs[k], _solo(cfgs[k], tmp_path / "solo"), param_atol=0.15,
                     eval_rtol=2e-2)


def test_member_checkpoint_loads_as_a_solo_learner(egac_population) -> None:
    cfgs, dirs = egac_population
    policy = load_policy(dirs[2])
    assert policy.config.algo.arc.cutoff_step == 100 and policy.config.seed == 3
    ckpt = load_checkpoint(dirs[2])
    env = ARAEnv(cfgs[2].env)
    learner = make_learner(cfgs[2], env, torch.device("cpu"))
    learner.load_state_dict(ckpt["state"]["learner"])
    obs = torch.zeros(2, 9)
    torch.testing.assert_close(learner.act(obs, 10**6, explore=False),
                               policy.learner.act(obs, 10**6, explore=False))
    env.load_state_dict(ckpt["state"]["env"])  # the member's envs, in the solo format


def test_members_differing_in_a_shared_key_are_refused(tmp_path: Path) -> None:
    a = compose_config(["+algo=ddpg", *TINY])
    b = compose_config(["+algo=ddpg", *TINY, "seed=1", "algo.batch_size=16"])
    with pytest.raises(ConfigError, match=r"algo\.batch_size: members of a population must "
                                          r"share it \(member 0: 32, member 1: 16\)"):
        train_population([a, b], [tmp_path / "a", tmp_path / "b"])
    assert not (tmp_path / "a").exists()


def test_dropout_is_refused_with_the_reason(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY, "algo.dropout=0.5"])
    with pytest.raises(ConfigError, match="algo.dropout: must be 0 in a population.*global"):
        train_population([cfg], [tmp_path / "a"])


# ---------------------------------------------------------------------- activity masks
def _stacked_tensors(pop: PopulationLearner) -> list[Tensor]:
    return [t for net in ("actor", "critic")
            for t in (*pop.params[net], *pop.targets[net], *pop.exp_avg[net],
                      *pop.exp_avg_sq[net], pop.steps[net])]


def _batch(gen: torch.Generator, k: int = 3, b: int = 32) -> Batch:
    obs = 0.1 * torch.randn(k, b, 9, generator=gen)
    return Batch(obs, 0.05 * torch.rand(k, b, 3, generator=gen), -torch.rand(k, b, generator=gen),
                 obs + 0.01 * torch.randn(k, b, 9, generator=gen),
                 (torch.rand(k, b, generator=gen) < 0.1).float())


@pytest.mark.parametrize("impl", ["vmap", "bmm"])
def test_an_inactive_member_is_left_exactly_untouched_even_when_nan(impl: str) -> None:
    cfgs = [compose_config(["+algo=egac", *TINY, f"seed={s}"]) for s in (1, 2, 3)]
    pops = [PopulationLearner(cfgs, 9, 3, 0.05, torch.device("cpu"), impl) for _ in range(2)]
    gen = torch.Generator().manual_seed(0)
    for pop in pops:
        pop.update(_batch(torch.Generator().manual_seed(9)), 0)  # every member has stepped
    with torch.no_grad():  # member 1 of the second population diverged
        for t in pops[1].params["critic"]:
            t[1].fill_(float("nan"))
    before = [[t[1].clone() for t in _stacked_tensors(pop)] for pop in pops]
    for step in range(1, 4):
        batch = _batch(gen)
        got = [pop.update(batch, step, active=[True, False, True]) for pop in pops]
        assert (got[1]["critic_loss"][1] == 0) and got[1]["critic_loss"].isfinite().all()
    for pop, old in zip(pops, before, strict=True):
        for t, o in zip(_stacked_tensors(pop), old, strict=True):
            torch.testing.assert_close(t[1], o, rtol=0, atol=0, equal_nan=True)
        assert pop.n_updates == [4, 1, 4]
    # The NaN neighbour changed nothing of the others, bit for bit.
    for a, b in zip(_stacked_tensors(pops[0]), _stacked_tensors(pops[1]), strict=True):
        torch.testing.assert_close(a[[0, 2]], b[[0, 2]], rtol=0, atol=0)


def test_members_with_their_own_learning_starts_equal_their_solo_runs(tmp_path: Path) -> None:
    # 1.5 updates per iteration: the carried fraction is each member's own.
    common = ["+algo=ddpg", *TINY, "train.updates_per_step=0.75"]
    cfgs = [compose_config([*common, "seed=5"]),
            compose_config([*common, "seed=6", "algo.learning_starts=150"])]
    dirs = [tmp_path / "a", tmp_path / "b"]
    results = train_population(cfgs, dirs)
    for cfg, d, result in zip(cfgs, dirs, results, strict=True):
        solo = Trainer(cfg, tmp_path / f"solo_{d.name}").train()
        assert result.updates == solo.updates
        _assert_same_run(d, solo.run_dir)
    assert results[0].updates > results[1].updates


# ------------------------------------------------------------------- failure isolation
# A legitimate config that diverges: a progress bonus beyond float32's range (finite as a
# Python float, as validation checks) makes the stored rewards inf or NaN, the first update
# (step 130) turns the member's parameters NaN, it acts with them on its envs until the
# check at the next log (step 150) finds it; step 100's checkpoint is good.
DIVERGING = ["seed=2", "algo.learning_starts=130", "algo.hrlp.mode=asymmetric",
             "algo.hrlp.progress_gain=1e39"]
CKPT = ["train.checkpoint_interval=100"]


def test_a_diverging_member_is_frozen_and_the_others_finish_as_without_it(
        tmp_path: Path) -> None:
    cfgs = [compose_config(["+algo=egac", *TINY, *CKPT, *m])
            for m in (["seed=1"], DIVERGING, ["seed=3"])]
    dirs = [tmp_path / f"m{k}" for k in range(3)]
    results = train_population(cfgs, dirs)
    failed = results[1]
    assert isinstance(failed, NonFiniteError)
    with pytest.raises(NonFiniteError) as solo:  # what its solo run says, and leaves
        Trainer(cfgs[1], tmp_path / "solo").train()
    assert "at step 150" in str(solo.value) and "step_000000100.pt" in str(solo.value)
    assert str(failed) == f"{dirs[1]}: " + str(solo.value).replace(str(tmp_path / "solo"),
                                                                    str(dirs[1]))
    assert sorted(p.name for p in (dirs[1] / "checkpoints").iterdir()) == ["step_000000100.pt"]
    assert load_checkpoint(dirs[1])["meta"]["global_step"] == 100
    pd.testing.assert_frame_equal(_episodes(dirs[1]).drop(columns="wall_time"),
                                  _episodes(tmp_path / "solo").drop(columns="wall_time"))
    assert not (dirs[1] / "final_eval.csv").exists()
    assert max(max(v) for v in _scalars(dirs[1]).values()) == 100  # nothing logged after
    # The two others, against the same two trained without their diverging neighbour.
    alone = [tmp_path / "a0", tmp_path / "a2"]
    train_population([cfgs[0], cfgs[2]], alone)
    for k, want in zip((0, 2), alone, strict=True):
        assert results[k].global_step == 300 and results[k].final_eval is not None
        _assert_same_run(dirs[k], want)


def test_a_population_whose_members_all_fail_returns_their_errors(tmp_path: Path) -> None:
    cfgs = [compose_config(["+algo=egac", *TINY, *m])
            for m in (DIVERGING, [*DIVERGING[1:], "seed=4"])]
    results = train_population(cfgs, [tmp_path / "a", tmp_path / "b"])
    assert all(isinstance(r, NonFiniteError) for r in results)
    assert "no checkpoint was written before it" in str(results[0])
    assert str(results[1]).startswith(f"{tmp_path / 'b'}: non-finite ")


# ----------------------------------------------------------------------------- resume
def _resumed(cfgs: list, dirs: list[Path]) -> list:
    return [dataclasses.replace(c, resume=str(d)) for c, d in zip(cfgs, dirs, strict=True)]


def assert_resumed_population_ends_as_uninterrupted(
        algo: str, members: list[list[str]], tmp_path: Path) -> tuple[list, list[Path], list]:
    """Train ``members`` with checkpoints, "kill" them after step 200's, resume: the same
    episodes, scalars and final learner state, bit for bit. Returns the configs, run dirs
    and the resumed run's results."""
    cfgs = [compose_config([f"+algo={algo}", *TINY, *CKPT, *m]) for m in members]
    dirs = [tmp_path / f"m{k}" for k in range(len(cfgs))]
    train_population(cfgs, dirs)
    for d in dirs:  # the uninterrupted run, kept; then "killed" after step 200's checkpoint
        shutil.copytree(d, tmp_path / f"whole_{d.name}")
        (d / "checkpoints" / "step_000000300.pt").unlink()
        (d / "final_eval.csv").unlink()
    trainer = PopulationTrainer(_resumed(cfgs, dirs), dirs)
    assert trainer.global_step == 200
    results = trainer.train()
    for d, result in zip(dirs, results, strict=True):
        whole = tmp_path / f"whole_{d.name}"
        pd.testing.assert_frame_equal(_episodes(d).drop(columns="wall_time"),
                                      _episodes(whole).drop(columns="wall_time"),
                                      check_exact=True)
        _assert_same_run(d, whole, param_atol=0.0)
        got, want = _scalars(d), _scalars(whole)
        assert got.keys() == want.keys()
        for tag in (t for t in want if not t.startswith("time/")):
            assert got[tag] == want[tag], tag
        assert result.global_step == 300
    return cfgs, dirs, results


def test_a_population_resumed_after_a_checkpoint_ends_as_the_uninterrupted_one(
        tmp_path: Path) -> None:
    cfgs, dirs, results = assert_resumed_population_ends_as_uninterrupted(
        "egac", [["seed=1"], ["seed=2", "algo.learning_starts=150"]], tmp_path)
    assert results[1].updates < results[0].updates  # each member's own count resumed
    # Run again, every member is done: their results, nothing trained or written.
    before = [_episodes(d) for d in dirs]
    again = train_population(_resumed(cfgs, dirs), dirs)
    for d, result, old, new in zip(dirs, again, before, results, strict=True):
        pd.testing.assert_frame_equal(_episodes(d), old)
        assert (result.global_step, result.updates, result.episodes) == (
            300, new.updates, new.episodes)
        assert result.final_eval.keys() == new.final_eval.keys()
        assert result.stats == pytest.approx(new.stats)
    # A re-run sweep with a job that had not started: done and fresh members together.
    mixed = train_population([*_resumed(cfgs[:1], dirs[:1]), cfgs[1]],
                             [dirs[0], tmp_path / "fresh"])
    assert mixed[0].updates == results[0].updates and mixed[1].global_step == 300
    _assert_same_run(tmp_path / "fresh", dirs[1])  # alone, not in K = 2: to rounding


def _fake_checkpoints(run_dir: Path, steps: Sequence[int]) -> None:
    for s in steps:
        save_checkpoint(checkpoint_path(run_dir, s), {"global_step": s}, {}, {})


def test_resume_takes_the_newest_intact_step_every_unfinished_member_has(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY])  # total_steps 300
    dirs = [tmp_path / f"m{k}" for k in range(3)]
    _fake_checkpoints(dirs[0], [100, 200, 300])  # done: left as it is
    _fake_checkpoints(dirs[1], [100, 200, 250])
    _fake_checkpoints(dirs[2], [100, 200])
    cfgs = _resumed([cfg] * 3, dirs)
    assert [c["meta"]["global_step"] for c in resume_checkpoints(cfgs, dirs)] == [300, 200, 200]
    path = checkpoint_path(dirs[2], 200)  # damaged: all go back to step 100
    path.write_bytes(path.read_bytes()[:-5] + b"XXXXX")
    with caplog.at_level("WARNING"):
        got = resume_checkpoints(cfgs, dirs)
    assert [c["meta"]["global_step"] for c in got] == [300, 100, 100]
    assert "member 1" in caplog.text and "not its newest checkpoint (step 250)" in caplog.text


def test_resume_refuses_what_cannot_work_naming_the_member(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=ddpg", *TINY])
    dirs = [tmp_path / "m0", tmp_path / "m1"]
    _fake_checkpoints(dirs[0], [100, 200])
    _fake_checkpoints(dirs[1], [150])
    with pytest.raises(ConfigError, match=r"resume: the members have no intact checkpoint at "
                                          r"a common step: member 0 has steps 200, 100; "
                                          r"member 1 \(.*m1\) lacks step 200; member 1 "
                                          r"\(.*m1\) lacks step 100"):
        train_population(_resumed([cfg] * 2, dirs), dirs)
    with pytest.raises(ConfigError, match=r"resume: member 1 resumes .*m0, not its own run "
                                          r"dir .*m1; a population resumes each member"):
        train_population(_resumed([cfg] * 2, [dirs[0], dirs[0]]), dirs)
    with pytest.raises(ConfigError, match=r"resume: member 0 resumes .*member 1 does not"):
        PopulationTrainer([dataclasses.replace(cfg, resume=str(dirs[0])), cfg],
                          [dirs[0], tmp_path / "new"])
    with pytest.raises(ConfigError, match=r"resume: member 1 cannot resume: checkpoint .*m2"):
        train_population(_resumed([cfg] * 2, [dirs[0], tmp_path / "m2"]),
                         [dirs[0], tmp_path / "m2"])
    with pytest.raises(FileExistsError, match="already holds another run's results"):
        train_population([cfg, cfg], dirs)  # a fresh population in used run dirs


# ------------------------------------------------------- keys that live in the members
GUIDE_MEMBERS = [
    ["seed=1", "algo.noise=gaussian", "algo.noise_scale=0.01", "algo.arc.schedule=linear",
     "algo.arc.cutoff_step=200", "algo.hrlp.mode=potential", "algo.hrlp.potential_scale=2.0"],
    ["seed=2", "algo.noise_scale=0.005", "algo.encourager.theta_e=[0.3,0.1]",
     "algo.arc.eta_cap=0.5", "algo.arc.cutoff_step=100", "algo.hrlp.mode=asymmetric",
     "algo.hrlp.progress_gain=3.0", "algo.hrlp.regress_gain=0.2"],
]


def test_members_differing_in_noise_guide_and_hrlp_equal_their_solo_runs(
        tmp_path: Path) -> None:
    cfgs = [compose_config(["+algo=egac", *TINY, *m]) for m in GUIDE_MEMBERS]
    dirs = [tmp_path / "a", tmp_path / "b"]
    train_population(cfgs, dirs)
    for cfg, d in zip(cfgs, dirs, strict=True):
        _assert_same_run(d, _solo(cfg, tmp_path / f"solo_{d.name}"))


def test_a_bf16_population_update_is_each_members_bf16_solo_update() -> None:
    cfgs = [compose_config(["+algo=egac", *TINY, "algo.precision=bf16", *m])
            for m in EGAC_MEMBERS[:2]]
    pop = PopulationLearner(cfgs, 9, 3, 0.05, torch.device("cpu"), "bmm")
    fp32 = PopulationLearner([dataclasses.replace(c, algo=dataclasses.replace(
        c.algo, precision="fp32")) for c in cfgs], 9, 3, 0.05, torch.device("cpu"), "bmm")
    solos = [ALGOS["egac"].learner(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    gen = torch.Generator().manual_seed(0)
    obs = 0.1 * torch.randn(2, 32, 9, generator=gen)
    batch = Batch(obs, 0.05 * torch.rand(2, 32, 3, generator=gen),
                  -torch.rand(2, 32, generator=gen),
                  obs + 0.01 * torch.randn(2, 32, 9, generator=gen),
                  (torch.rand(2, 32, generator=gen) < 0.1).float())
    got, ref = pop.update(batch, 0), fp32.update(batch, 0)
    assert not torch.equal(got["critic_loss"], ref["critic_loss"])  # bf16 products ran
    for k, solo in enumerate(solos):
        want = solo.update(Batch(*(getattr(batch, f.name)[k]
                                   for f in dataclasses.fields(batch))), 0)
        for name, v in want.items():
            assert got[name].dtype == torch.float32
            torch.testing.assert_close(got[name][k], v, rtol=1e-2, atol=2e-3)
    assert all(p.dtype == torch.float32 for p in pop.params["actor"] + pop.exp_avg["critic"])


def test_the_compiled_update_is_one_graph_for_members_differing_in_scalars_and_masks(
        ) -> None:
    members = [["seed=1", "algo.lr_actor=3e-3", "algo.gamma=0.9", "algo.tau=0.01"],
               ["seed=2", "algo.arc.eta_cap=0.5", "algo.lr_critic=2e-3"],
               ["seed=3", "algo.encourager.theta_e=[0.3,0.1]", "algo.tau=0.02"]]
    cfgs = [compose_config(["+algo=egac", *TINY, *m]) for m in members]
    compiled = PopulationLearner([dataclasses.replace(c, algo=dataclasses.replace(
        c.algo, compile=True)) for c in cfgs], 9, 3, 0.05, torch.device("cpu"), "bmm")
    eager = PopulationLearner(cfgs, 9, 3, 0.05, torch.device("cpu"), "bmm")
    torch._dynamo.reset()
    counters = torch._dynamo.utils.counters
    before = counters["stats"]["unique_graphs"]
    gen = torch.Generator().manual_seed(0)
    for step, active in enumerate([None, None, [True, False, True], [False, True, True]]):
        batch = _batch(gen)
        got = compiled.update(batch, step, active)
        want = eager.update(batch, step, active)
        for name in want:
            torch.testing.assert_close(got[name], want[name], rtol=1e-5, atol=1e-6)
    assert compiled._update_step.compiled
    assert counters["stats"]["unique_graphs"] - before == 1
    for a, b in zip(_stacked_tensors(compiled), _stacked_tensors(eager), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


ACTING_MEMBERS = [["seed=1"],
                  ["seed=2", "algo.noise=gaussian", "algo.noise_scale=0.01",
                   "algo.learning_starts=80"],
                  ["seed=3", "algo.arc.cutoff_step=100", "algo.arc.schedule=linear"],
                  ["seed=2", "algo.arc.eta_cap=0.5", "algo.encourager.theta_e=[0.3,0.1]",
                   "algo.noise_scale=0"]]


@pytest.mark.parametrize("algo", ["egac", "ddpg"])
def test_batched_acting_is_each_members_solo_act(algo: str) -> None:
    # Warm-ups end at 64 and 80, one guide's cap decays to its cutoff at 100.
    guide = algo == "egac"
    cfgs = [compose_config([f"+algo={algo}", *TINY,
                            *(m if guide else [o for o in m if ".arc." not in o
                                               and ".encourager." not in o])])
            for m in ACTING_MEMBERS]
    pop = PopulationLearner(cfgs, 9, 3, 0.05, torch.device("cpu"), "bmm")
    solos = [ALGOS[algo].learner(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    gen = torch.Generator().manual_seed(0)
    for step in (0, 50, 64, 70, 80, 90, 100, 120):
        obs = 0.1 * torch.randn(4, 2, 9, generator=gen)
        acting = [True, True, True, step < 90]  # member 3 frozen from step 90 on
        got = pop.act(obs, step, acting)
        for k, solo in enumerate(solos):
            if not acting[k]:
                assert (got[k] == 0).all()
                continue
            want = solo.act(obs[k], step)
            exact = step < (80 if k == 1 else 64)  # warm-up draws: bit for bit
            torch.testing.assert_close(got[k], want, rtol=0, atol=0 if exact else 1e-7)
            a, b = pop.act_metrics(k), solo.act_metrics()
            assert a.keys() == b.keys()
            for name in b:
                torch.testing.assert_close(a[name], b[name], rtol=0, atol=1e-6)
