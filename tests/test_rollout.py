"""egac.rollout: held-out episodes of a policy, recorded per env and episode."""

from __future__ import annotations

import pytest
import torch

from egac.algos.guide import Encourager, EncouragerConfig
from egac.compose import compose_config
from egac.rollout import evaluation_env, random_policy, rollout

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def cfg():  # type: ignore[no-untyped-def]
    return compose_config(["+algo=ddpg", "env.max_episode_steps=12"])


def test_rollout_records_consecutive_episodes_of_every_env(cfg) -> None:  # type: ignore[no-untyped-def]
    env = evaluation_env(cfg, num_envs=8)
    eps = rollout(random_policy(cfg.env.action_bound), env, episodes_per_env=3)
    assert eps.returns.shape == eps.lengths.shape == eps.success.shape == (8, 3)
    assert not eps.returns.isnan().any() and not eps.final_error.isnan().any()
    # A random arm rarely reaches the target within 12 steps: most episodes time out.
    assert ((eps.lengths >= 1) & (eps.lengths <= 12)).all()
    assert (eps.lengths == 12).float().mean() > 0.5
    # A successful episode ends at the step its error came within the threshold.
    assert (eps.final_error[eps.success] <= cfg.env.success_threshold).all()
    frame = eps.to_frame()
    assert len(frame) == 24 and list(frame["episode"][:3]) == [0, 1, 2]


def test_encourager_reaches_targets_the_random_policy_misses(cfg) -> None:  # type: ignore[no-untyped-def]
    bound = cfg.env.action_bound
    enc = rollout(Encourager(EncouragerConfig(), bound), evaluation_env(cfg, 16), 2).summary()
    rnd = rollout(random_policy(bound), evaluation_env(cfg, 16), 2).summary()
    assert enc["success"] >= 0.9 > rnd["success"]
    assert enc["length"] < rnd["length"] and enc["return"] > rnd["return"]


def test_evaluation_episodes_are_the_same_for_every_policy(cfg) -> None:  # type: ignore[no-untyped-def]
    first = evaluation_env(cfg, 4).reset()
    again = evaluation_env(cfg, 4).reset()
    training = evaluation_env(cfg, 4, seed=cfg.seed).reset()
    assert torch.equal(first, again) and not torch.equal(first, training)
