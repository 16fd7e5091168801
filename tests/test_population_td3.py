"""TD3 populations (egac/population/td3.py): K TD3 members in one process, each exactly its
solo TD3. Tiny networks, uncompiled updates, short runs (helpers of test_population.py)."""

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

from egac.algos.td3 import TD3
from egac.buffer import Batch
from egac.checkpoint import load_checkpoint
from egac.compose import compose_config
from egac.evaluate import load_policy
from egac.population.td3 import PopulationTD3
from egac.population.trainer import PopulationTrainer, train_population
from egac.trainer import Trainer, float_tensors

pytestmark = pytest.mark.usefixtures("one_thread")

TD3_MEMBERS = [["seed=1"], ["seed=2", "algo.lr_actor=3e-3", "algo.tau=0.01"],
               ["seed=3", "algo.lr_critic=2e-3", "algo.gamma=0.9"]]


def _member(batch: Batch, k: int) -> Batch:
    return Batch(*(getattr(batch, f.name)[k] for f in dataclasses.fields(batch)))


def _stacked_tensors(pop: PopulationTD3) -> list[Tensor]:
    return [t for net in pop.params
            for t in (*pop.params[net], *pop.targets[net], *pop.exp_avg[net],
                      *pop.exp_avg_sq[net], pop.steps[net])]


def test_stacked_td3_update_is_each_members_solo_update() -> None:
    cfgs = [compose_config(["+algo=td3", *TINY, *m]) for m in TD3_MEMBERS]
    pop = PopulationTD3(cfgs, 9, 3, 0.05, torch.device("cpu"))
    solos = [TD3(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    gen = torch.Generator().manual_seed(0)
    for step in range(5):  # delay 2: actor steps on updates 2 and 4
        batch = _batch(gen)
        got = pop.update(batch, step)
        for k, solo in enumerate(solos):
            want = solo.update(_member(batch, k), step)
            assert got.keys() == want.keys()
            for name, v in want.items():
                torch.testing.assert_close(got[name][k], v, rtol=1e-5, atol=1e-6, msg=name)
    for k, solo in enumerate(solos):
        got_sd, want_sd = pop.member_state_dict(k), solo.state_dict()
        assert got_sd["n_updates"] == want_sd["n_updates"] == 5
        got_f = dict(float_tensors(got_sd))
        for name, t in float_tensors(want_sd):
            torch.testing.assert_close(got_f[name], t, rtol=0, atol=1e-6, msg=name)
        assert torch.equal(pop.members[k].generator.get_state(), solo.generator.get_state())


def test_td3_members_counting_their_own_updates_take_their_own_delayed_steps() -> None:
    # Member 1 starts one update later (its learning_starts): its actor steps on the
    # population's updates 3 and 5, member 0's on 2 and 4.
    cfgs = [compose_config(["+algo=td3", *TINY, f"seed={s}"]) for s in (1, 2)]
    pop = PopulationTD3(cfgs, 9, 3, 0.05, torch.device("cpu"))
    solos = [TD3(9, 3, 0.05, c.algo, "cpu", c.seed) for c in cfgs]
    gen = torch.Generator().manual_seed(0)
    for step in range(5):
        batch = _batch(gen, k=2)
        active = [True, step > 0]
        got = pop.update(batch, step, active)
        for k, solo in enumerate(solos):
            if active[k]:
                want = solo.update(_member(batch, k), step)
                for name, v in want.items():
                    torch.testing.assert_close(got[name][k], v, rtol=1e-5, atol=1e-6)
    assert pop.n_updates == [5, 4]
    for k, solo in enumerate(solos):
        got_f = dict(float_tensors(pop.member_state_dict(k)))
        for name, t in float_tensors(solo.state_dict()):
            torch.testing.assert_close(got_f[name], t, rtol=0, atol=1e-6, msg=name)


def test_an_inactive_td3_member_is_left_exactly_untouched_even_when_nan() -> None:
    cfgs = [compose_config(["+algo=td3", *TINY, f"seed={s}"]) for s in (1, 2, 3)]
    pops = [PopulationTD3(cfgs, 9, 3, 0.05, torch.device("cpu")) for _ in range(2)]
    for pop in pops:
        for step in range(2):  # every member has stepped its critic and actor
            pop.update(_batch(torch.Generator().manual_seed(9)), step)
    with torch.no_grad():
        for t in pops[1].params["critic"]:
            t[1].fill_(float("nan"))
    before = [[t[1].clone() for t in _stacked_tensors(pop)] for pop in pops]
    generators = [pop.members[1].generator.get_state() for pop in pops]
    gen = torch.Generator().manual_seed(0)
    for step in range(2, 6):
        batch = _batch(gen)
        got = [pop.update(batch, step, active=[True, False, True]) for pop in pops]
        for name, v in got[1].items():
            assert v[1] == 0 and v.isfinite().all(), name
    for pop, old, state in zip(pops, before, generators, strict=True):
        for t, o in zip(_stacked_tensors(pop), old, strict=True):
            torch.testing.assert_close(t[1], o, rtol=0, atol=0, equal_nan=True)
        assert torch.equal(pop.members[1].generator.get_state(), state)
        assert pop.n_updates == [6, 2, 6]
    for a, b in zip(_stacked_tensors(pops[0]), _stacked_tensors(pops[1]), strict=True):
        torch.testing.assert_close(a[[0, 2]], b[[0, 2]], rtol=0, atol=0)


TD3_RUNS = [["seed=4"], ["seed=9", "algo.lr_actor=3e-3", "algo.learning_starts=100"]]


def test_a_td3_population_of_one_is_the_solo_run_bit_for_bit(tmp_path: Path) -> None:
    cfg = compose_config(["+algo=td3", *TINY, *TD3_RUNS[0]])
    train_population([cfg], [tmp_path / "pop"])
    # Bit for bit on the Xeon, to rounding on the AMD CPUs (ALONE).
    _assert_same_run(tmp_path / "pop", _solo(cfg, tmp_path / "solo"), **ALONE)


def test_td3_members_of_two_equal_their_solo_runs_and_load_as_solo_td3(
        tmp_path: Path) -> None:
    cfgs = [compose_config(["+algo=td3", *TINY, *m]) for m in TD3_RUNS]
    dirs = [tmp_path / "a", tmp_path / "b"]
    assert isinstance(PopulationTrainer(cfgs, [tmp_path / "x", tmp_path / "y"]).learner,
                      PopulationTD3)
    results = train_population(cfgs, dirs)
    for cfg, d, result in zip(cfgs, dirs, results, strict=True):
        solo = Trainer(cfg, tmp_path / f"solo_{d.name}").train()
        assert result.updates == solo.updates
        # K = 2: batched products round differently (tests/test_population_sac.py's
        # test_sac_members_of_two_equal_their_solo_runs says what that leaves).
        _assert_same_run(d, solo.run_dir, param_atol=0.15, final_eval=False)
    policy = load_policy(dirs[1])
    assert isinstance(policy.learner, TD3) and policy.config.seed == 9
    assert load_checkpoint(dirs[1])["state"]["learner"]["n_updates"] == results[1].updates


def test_a_resumed_td3_population_ends_as_the_uninterrupted_one(tmp_path: Path) -> None:
    # Member 1's later learning_starts: its delayed steps fall on other global steps.
    assert_resumed_population_ends_as_uninterrupted("td3", TD3_RUNS, tmp_path)
