"""SAC populations (egac/population/sac.py): K SAC members in one process, each exactly its
solo SAC. Tiny networks, uncompiled updates, short runs (helpers of test_population.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from test_population import (
    ALONE,
    TINY,
    _assert_same_run,
    _batch,
    _solo,
    assert_resumed_population_ends_as_uninterrupted,
)
from torch import Tensor

from egac.algos.sac import SAC
from egac.buffer import Batch
from egac.checkpoint import load_checkpoint
from egac.checks import ConfigError
from egac.compose import compose_config
from egac.evaluate import load_policy
from egac.population.sac import PopulationSAC
from egac.population.trainer import PopulationTrainer, train_population
from egac.sim.env import ARAEnv
from egac.trainer import float_tensors, make_learner

pytestmark = pytest.mark.usefixtures("one_thread")

# Every per-member scalar of the batched update differs somewhere.
SAC_MEMBERS = [["seed=1"], ["seed=2", "algo.lr_actor=3e-3", "algo.tau=0.01"],
               ["seed=3", "algo.lr_critic=2e-3", "algo.gamma=0.9"],
               ["seed=2", "algo.lr_ent_coef=1e-2", "algo.target_entropy=-1.5",
                "algo.ent_coef_init=0.5"]]


def _member(batch: Batch, k: int) -> Batch:
    return Batch(*(getattr(batch, f.name)[k] for f in dataclasses.fields(batch)))


def _stacked_tensors(pop: PopulationSAC) -> list[Tensor]:
    """Everything an update may change: parameters (log α among them), target critics,
    Adam moments and step counts."""
    return [t for net in pop.params
            for t in (*pop.params[net], *pop.targets.get(net, []), *pop.exp_avg[net],
                      *pop.exp_avg_sq[net], pop.steps[net])]


def test_stacked_sac_update_is_each_members_solo_update() -> None:
    cfgs = [compose_config(["+algo=sac", *TINY, *m]) for m in SAC_MEMBERS]
    pop = PopulationSAC(cfgs, 9, 3, 0.05, torch.device("cpu"))
    solos = [SAC(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    gen = torch.Generator().manual_seed(0)
    for step in range(4):
        batch = _batch(gen, k=len(cfgs))
        got = pop.update(batch, step)
        for k, solo in enumerate(solos):
            want = solo.update(_member(batch, k), step)
            assert got.keys() == want.keys()
            for name, v in want.items():
                torch.testing.assert_close(got[name][k], v, rtol=1e-5, atol=1e-6, msg=name)
    for k, solo in enumerate(solos):
        got_sd = dict(float_tensors(pop.member_state_dict(k)))
        want_sd = dict(float_tensors(solo.state_dict()))
        assert got_sd.keys() == want_sd.keys() and ".log_ent_coef" in want_sd
        for name, t in want_sd.items():
            torch.testing.assert_close(got_sd[name], t, rtol=0, atol=1e-6, msg=name)
        assert torch.equal(pop.members[k].generator.get_state(), solo.generator.get_state())
    # Each member tuned its own α: four different temperatures.
    assert len(set(pop.params["ent_coef"][0].tolist())) == len(cfgs)


def test_a_fixed_temperature_population_update_is_each_members_solo_update() -> None:
    cfgs = [compose_config(["+algo=sac", *TINY, "algo.ent_coef=0.05", *m])
            for m in SAC_MEMBERS[:2]]
    pop = PopulationSAC(cfgs, 9, 3, 0.05, torch.device("cpu"))
    solos = [SAC(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    batch = _batch(torch.Generator().manual_seed(0), k=2)
    got = pop.update(batch, 0)
    assert "ent_coef_loss" not in got and "ent_coef" not in pop.steps
    for k, solo in enumerate(solos):
        for name, v in solo.update(_member(batch, k), 0).items():
            torch.testing.assert_close(got[name][k], v, rtol=1e-5, atol=1e-6, msg=name)


def test_a_bf16_sac_population_update_is_each_members_bf16_solo_update() -> None:
    cfgs = [compose_config(["+algo=sac", *TINY, "algo.precision=bf16", *m])
            for m in SAC_MEMBERS[:2]]
    pop = PopulationSAC(cfgs, 9, 3, 0.05, torch.device("cpu"))
    fp32 = PopulationSAC([dataclasses.replace(c, algo=dataclasses.replace(
        c.algo, precision="fp32")) for c in cfgs], 9, 3, 0.05, torch.device("cpu"))
    solos = [SAC(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    batch = _batch(torch.Generator().manual_seed(0), k=2)
    got, ref = pop.update(batch, 0), fp32.update(batch, 0)
    assert not torch.equal(got["critic_loss"], ref["critic_loss"])  # bf16 products ran
    for k, solo in enumerate(solos):
        for name, v in solo.update(_member(batch, k), 0).items():
            assert got[name].dtype == torch.float32
            torch.testing.assert_close(got[name][k], v, rtol=1e-2, atol=2e-3, msg=name)
    assert all(p.dtype == torch.float32 for p in pop.params["actor"] + pop.exp_avg["critic"])


def test_an_inactive_sac_member_is_left_exactly_untouched_even_when_nan() -> None:
    cfgs = [compose_config(["+algo=sac", *TINY, f"seed={s}"]) for s in (1, 2, 3)]
    pops = [PopulationSAC(cfgs, 9, 3, 0.05, torch.device("cpu")) for _ in range(2)]
    for pop in pops:
        pop.update(_batch(torch.Generator().manual_seed(9)), 0)  # every member has stepped
    with torch.no_grad():  # member 1 of the second population diverged
        for t in pops[1].params["critic"]:
            t[1].fill_(float("nan"))
    before = [[t[1].clone() for t in _stacked_tensors(pop)] for pop in pops]
    generators = [[m.generator.get_state() for m in pop.members] for pop in pops]
    gen = torch.Generator().manual_seed(0)
    for step in range(1, 4):
        batch = _batch(gen)
        got = [pop.update(batch, step, active=[True, False, True]) for pop in pops]
        for name, v in got[1].items():
            assert v[1] == 0 and v.isfinite().all(), name
    for pop, old, states in zip(pops, before, generators, strict=True):
        for t, o in zip(_stacked_tensors(pop), old, strict=True):
            torch.testing.assert_close(t[1], o, rtol=0, atol=0, equal_nan=True)
        assert torch.equal(pop.members[1].generator.get_state(), states[1])  # drew nothing
        assert pop.n_updates == [4, 1, 4]
    # The NaN neighbour changed nothing of the others, bit for bit.
    for a, b in zip(_stacked_tensors(pops[0]), _stacked_tensors(pops[1]), strict=True):
        torch.testing.assert_close(a[[0, 2]], b[[0, 2]], rtol=0, atol=0)


def test_a_sac_population_refuses_mixed_temperature_modes() -> None:
    cfgs = [compose_config(["+algo=sac", *TINY, *m])
            for m in (["seed=1"], ["seed=2", "algo.ent_coef=0.1"])]
    with pytest.raises(ConfigError, match=r"algo\.ent_coef: members of a population must all"):
        PopulationSAC(cfgs, 9, 3, 0.05, torch.device("cpu"))


# ---------------------------------------------------------------------------- training
SAC_RUNS = [["seed=4"], ["seed=9", "algo.lr_actor=3e-3", "algo.lr_critic=2e-3"]]


@pytest.fixture(scope="module")
def sac_population(tmp_path_factory: pytest.TempPathFactory) -> tuple[list, list[Path]]:
    root = tmp_path_factory.mktemp("sac_pop")
    cfgs = [compose_config(["+algo=sac", *TINY, *m]) for m in SAC_RUNS]
    dirs = [root / f"m{k}" for k in range(len(cfgs))]
    train_population(cfgs, dirs)
    return cfgs, dirs


def test_a_population_trainer_of_sac_configs_trains_sac_members(tmp_path: Path) -> None:
    cfgs = [compose_config(["+algo=sac", *TINY, *m]) for m in SAC_RUNS]
    trainer = PopulationTrainer(cfgs, [tmp_path / "a", tmp_path / "b"])
    assert isinstance(trainer.learner, PopulationSAC)
    assert [m.generator.initial_seed() for m in trainer.learner.members] == [4, 9]


def test_a_sac_population_of_one_is_the_solo_run_bit_for_bit(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=sac", *TINY, *SAC_RUNS[0]])
    train_population([cfg], [tmp_path / "pop"])
    # Bit for bit on the Xeon, to rounding on the AMD CPUs (ALONE).
    _assert_same_run(tmp_path / "pop", _solo(cfg, tmp_path / "solo"), **ALONE)


@pytest.mark.parametrize("k", [0, 1])
def test_sac_members_of_two_equal_their_solo_runs(sac_population, tmp_path: Path,
                                                   k: int) -> None:
    # Inside K = 2 the products are batched with another blocking, and ~240 updates of
    # that rounding leave the parameters some tens of lr apart (test_population.py's
    # _assert_same_run says why): the training episodes agree, but the deterministic
    # policy's final evaluation error moved by ~1% for seed 4, beyond its 2e-3 (a
    # population of one is bit-equal, final evaluation included, test above).
    cfgs, dirs = sac_population
    _assert_same_run(dirs[k], _solo(cfgs[k], tmp_path / "solo"), param_atol=0.15,
                     final_eval=False)


def test_a_sac_member_checkpoint_loads_as_a_solo_sac(sac_population) -> None:
    cfgs, dirs = sac_population
    policy = load_policy(dirs[1])
    assert policy.config.algo.name == "sac" and policy.config.seed == 9
    ckpt = load_checkpoint(dirs[1])
    learner = make_learner(cfgs[1], ARAEnv(cfgs[1].env), torch.device("cpu"))
    assert isinstance(learner, SAC)
    learner.load_state_dict(ckpt["state"]["learner"])
    obs = 0.1 * torch.randn(2, 9, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(learner.act(obs, 10**6, explore=False),
                               policy.learner.act(obs, 10**6, explore=False))
    # The member's own temperature, not the initial one.
    assert ckpt["state"]["learner"]["log_ent_coef"] != torch.tensor(0.1).log()


def test_a_resumed_sac_population_ends_as_the_uninterrupted_one(tmp_path: Path) -> None:
    assert_resumed_population_ends_as_uninterrupted(
        "sac", [SAC_RUNS[0], [*SAC_RUNS[1], "algo.learning_starts=150"]], tmp_path)
