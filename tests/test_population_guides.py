"""Every guide on every learner in a population (issue 13 on issue 12's launcher): members
with ``guide=arc|residual|jsrl|demos`` on DDPG, TD3 and SAC are each their solo guided run.
Tiny networks, uncompiled updates, short runs (helpers of test_population.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from test_population import ALONE, TINY, _assert_same_run, _batch, _scalars, _solo

from egac.algos.guided import Guided
from egac.buffer import Batch
from egac.compose import compose_config
from egac.config import make_learner
from egac.population.sac import make_population_learner
from egac.population.sweep import why_solo
from egac.population.trainer import train_population
from egac.trainer import float_tensors

pytestmark = pytest.mark.usefixtures("one_thread")

# Under TINY (300 steps, 40-step episodes, 2 envs) each guide acts within the budget and
# stops acting inside it too (as benchmarks/guided_rl.py's --smoke settings); the second
# member differs in its seed and in one of its guide's keys.
GUIDE_MEMBERS = {
    "arc": [["seed=3", "algo.arc.cutoff_step=150"],
            ["seed=8", "algo.arc.cutoff_step=100", "algo.arc.eta_cap=0.3"]],
    "residual": [["seed=3"], ["seed=8", "algo.residual.random_warmup=true"]],
    "jsrl": [["seed=3", "algo.jsrl.h0=40", "algo.jsrl.window=4"],
             ["seed=8", "algo.jsrl.h0=20", "algo.jsrl.window=2", "algo.jsrl.stages=2"]],
    "demos": [["seed=3", "algo.demos.steps=120"], ["seed=8", "algo.demos.steps=80"]],
}
PAIRS = [("ddpg", "residual"), ("ddpg", "jsrl"), ("ddpg", "demos"),
         ("td3", "arc"), ("td3", "residual"), ("td3", "jsrl"), ("td3", "demos"),
         ("sac", "arc"), ("sac", "residual"), ("sac", "jsrl"), ("sac", "demos")]
"""Every learner+guide pair but DDPG+arc (Eg-ac: tests/test_population.py)."""
BIT_FOR_BIT = [("sac", "residual"), ("td3", "arc"), ("sac", "jsrl"), ("td3", "demos")]
"""The pairs trained as a population of one (bit for bit); the others as members of two."""
GUIDE_TAG = {"arc": "guide/eta_mean", "residual": None, "jsrl": "guide/jsrl_horizon",
             "demos": "guide/demo_transitions"}


def _cfgs(algo: str, guide: str) -> list:
    return [compose_config([f"+algo={algo}", f"guide={guide}", *TINY, *m])
            for m in GUIDE_MEMBERS[guide]]


@pytest.mark.parametrize(("algo", "guide"), PAIRS)
def test_every_guide_on_every_learner_is_a_population_member(algo: str, guide: str) -> None:
    cfgs = _cfgs(algo, guide)
    assert all(why_solo(c) is None for c in cfgs)
    pop = make_population_learner(cfgs, 9, 3, 0.05, torch.device("cpu"))
    assert all(isinstance(m, Guided) and guide == m.guide.NAME for m in pop.members)


def _member(batch: Batch, k: int) -> Batch:
    return Batch(*(getattr(batch, f.name)[k] for f in dataclasses.fields(batch)))


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_a_stacked_arc_update_is_each_members_solo_guided_update(algo: str) -> None:
    # Member 0's guide stops at step 2 (its cutoff), member 1's stays on: the actor loss
    # scores the blend for one member and the learner's own action for the other, in one
    # batched update, as each solo update does.
    cfgs = [compose_config([f"+algo={algo}", "guide=arc", *TINY, *m])
            for m in (["seed=1", "algo.arc.cutoff_step=2"],
                      ["seed=2", "algo.arc.cutoff_step=100", "algo.arc.eta_cap=0.4"])]
    pop = make_population_learner(cfgs, 9, 3, 0.05, torch.device("cpu"))
    solos = [make_learner(c.algo, 9, 3, 0.05, "cpu", c.seed) for c in cfgs]
    gen = torch.Generator().manual_seed(0)
    for step in range(4):
        batch = _batch(gen, k=2)
        got = pop.update(batch, step)
        for k, solo in enumerate(solos):
            want = solo.update(_member(batch, k), step)
            for name, v in want.items():
                torch.testing.assert_close(got[name][k], v, rtol=1e-5, atol=1e-6, msg=name)
    for k, solo in enumerate(solos):
        got_sd = dict(float_tensors(pop.member_state_dict(k)))
        want_sd = dict(float_tensors(solo.state_dict()))
        assert got_sd.keys() == want_sd.keys()
        for name, t in want_sd.items():
            torch.testing.assert_close(got_sd[name], t, rtol=0, atol=1e-6, msg=name)
        # η was drawn from each member's own ARC stream, as often as solo.
        assert torch.equal(pop.members[k].guide.arc.generator.get_state(),
                           solo.guide.arc.generator.get_state())


def test_the_blend_changes_the_stacked_actor_step() -> None:
    """The test above is not vacuous: without the blend the actor's step differs."""
    cfgs = [compose_config(["+algo=sac", *TINY, "seed=1", *g])
            for g in (["guide=arc", "algo.arc.cutoff_step=100"], [])]
    pops = [make_population_learner([c], 9, 3, 0.05, torch.device("cpu")) for c in cfgs]
    batch = _batch(torch.Generator().manual_seed(0), k=1)
    out = [p.update(batch, 0) for p in pops]
    assert not torch.equal(out[0]["actor_loss"], out[1]["actor_loss"])


@pytest.mark.parametrize(("algo", "guide"), [p for p in PAIRS if p not in BIT_FOR_BIT])
def test_guided_members_of_two_equal_their_solo_runs(algo: str, guide: str,
                                                     tmp_path: Path) -> None:
    cfgs = _cfgs(algo, guide)
    dirs = [tmp_path / "a", tmp_path / "b"]
    results = train_population(cfgs, dirs)
    assert all(r.global_step == 300 for r in results)
    for cfg, d in zip(cfgs, dirs, strict=True):
        # Within K = 2 the products are batched with another blocking, so parameters end
        # some tens of lr apart after ~240 updates (test_population.py's _assert_same_run);
        # the episodes, the guide's effect on them included, agree to rounding.
        _assert_same_run(d, _solo(cfg, tmp_path / f"solo_{d.name}"), param_atol=0.15,
                         final_eval=False)
        tag = GUIDE_TAG[guide]
        if tag is not None:  # the guide's own scalars are the solo run's
            got, want = _scalars(d)[tag], _scalars(tmp_path / f"solo_{d.name}")[tag]
            assert got.keys() == want.keys()
            for step, v in want.items():
                assert got[step] == pytest.approx(v, rel=1e-4, abs=1e-6), (tag, step)


@pytest.mark.parametrize(("algo", "guide"), BIT_FOR_BIT)
def test_a_guided_population_of_one_is_the_solo_run_bit_for_bit(algo: str, guide: str,
                                                                 tmp_path: Path) -> None:
    # As tests/test_population_sac.py's unguided SAC population of one (a DDPG population's
    # batched products differ from the solo ones by rounding even at K = 1:
    # test_population.py's test_population_of_one_is_the_solo_run).
    cfg = _cfgs(algo, guide)[1]
    train_population([cfg], [tmp_path / "pop"])
    # Bit for bit on the Xeon, to rounding on the AMD CPUs (ALONE).
    _assert_same_run(tmp_path / "pop", _solo(cfg, tmp_path / "solo"), **ALONE)


def test_a_guided_sweep_through_the_launcher_trains_one_population_per_learner(
        tmp_path: Path) -> None:
    # A real Hydra multirun: Eg-TD3 and JSRL-on-SAC jobs whose guide keys differ, each
    # learner+guide one population of its seeds and settings, not solo jobs.
    from test_population_launcher import sweep

    from egac import analysis

    proc = sweep(tmp_path, "td3", "+algo=td3", "guide=arc", "algo.arc.cutoff_step=100,200",
                 "seed=0,1", "hydra/launcher=population")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "4 jobs in 1 units" in proc.stderr and "jobs 0, 1, 2, 3 as one population" in (
        proc.stderr) and "runs solo" not in proc.stderr
    proc = sweep(tmp_path, "sac", "+algo=sac", "guide=jsrl", "algo.jsrl.h0=20,40",
                 "algo.jsrl.window=2", "hydra/launcher=population")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "jobs 0, 1 as one population" in proc.stderr and "runs solo" not in proc.stderr
    for name, tag, n in (("td3", "guide/eta_mean", 4), ("sac", "guide/jsrl_horizon", 2)):
        loaded = analysis.load(tmp_path / name)
        assert len(loaded.runs) == n
        got = loaded.scalars[loaded.scalars["tag"] == tag]
        assert got["run"].nunique() == n and (got["value"] > 0).any(), name


@pytest.mark.parametrize(("algo", "guide"), [("sac", "jsrl"), ("ddpg", "residual")])
def test_a_resumed_guided_population_ends_as_the_uninterrupted_one(algo: str, guide: str,
                                                                   tmp_path: Path) -> None:
    # The guide's state (JSRL's stage, ring of returns and per-env step counts; the
    # residual's evaluation encourager; every encourager's e(k-1)) is in each member's
    # checkpoint: killed after step 200 and resumed, the runs end bit for bit as before.
    from test_population import assert_resumed_population_ends_as_uninterrupted

    assert_resumed_population_ends_as_uninterrupted(
        algo, [[f"guide={guide}", *m] for m in GUIDE_MEMBERS[guide]], tmp_path)
