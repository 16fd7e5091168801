"""Population training (egac/population/): K members in one process, each exactly its solo
run. Tiny networks, uncompiled updates, short runs."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from egac.buffer import ReplayBuffer
from egac.compose import compose_config
from egac.population.buffer import StackedReplayBuffer
from egac.population.env import make_population_env, members
from egac.sim.config import EnvConfig
from egac.sim.env import ARAEnv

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
