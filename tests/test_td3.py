"""TD3 (egac/algos/td3.py): twin critics, target policy smoothing, delayed actor steps;
DDPG is its special case (one critic, no smoothing, delay 1)."""

from __future__ import annotations

import io
from typing import Any

import pytest
import torch
from test_ddpg import ACT, BOUND, OBS, params, random_batch
from test_ddpg import small_cfg as ddpg_small_cfg
from torch import Tensor, nn

from egac.algos import DDPG, TD3, DDPGConfig, TD3Config
from egac.algos.td3 import compute_loss_q, compute_q_target
from egac.buffer import Batch
from egac.nets import TwinCritic

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def small_cfg(**kw: Any) -> TD3Config:
    return ddpg_small_cfg(TD3Config, **kw)


def moved(before: list[Tensor], module: nn.Module) -> bool:
    return any(not torch.equal(a, b) for a, b in zip(before, params(module), strict=True))


def test_td3_has_twin_critics_and_ddpg_one() -> None:
    td3 = TD3(OBS, ACT, BOUND, small_cfg())
    ddpg = DDPG(OBS, ACT, BOUND, DDPGConfig(**{k: v for k, v in vars(small_cfg()).items()
                                               if k in DDPGConfig.__dataclass_fields__}))
    assert isinstance(td3.critic, TwinCritic) and not isinstance(ddpg.critic, TwinCritic)
    assert td3.variant == (2, 2, 0.2, 0.5)
    assert ddpg.variant == (1, 1, 0.0, 0.0)


def test_target_takes_the_smaller_twin_value_of_the_smoothed_target_action() -> None:
    agent = TD3(OBS, ACT, BOUND, small_cfg(), seed=3)
    batch = random_batch()
    noise = 0.05 * torch.randn(batch.action.shape, generator=torch.Generator().manual_seed(1))
    clip = 0.5 * BOUND
    y = compute_q_target(agent.actor_target, agent.critic_target, batch, 0.9, noise, clip,
                         BOUND)
    with torch.no_grad():
        a = (agent.actor_target(batch.next_obs) + noise.clamp(-clip, clip)).clamp(-BOUND, BOUND)
        q1, q2 = agent.critic_target(batch.next_obs, a)
    expected = batch.reward + 0.9 * (1 - batch.terminated) * torch.minimum(q1, q2)
    torch.testing.assert_close(y, expected)
    assert (noise.abs() > clip).any()  # the clip was exercised
    # Twin critics' loss: the sum of the two squared TD errors (Fujimoto et al., SB3's TD3).
    loss = compute_loss_q(agent.critic, batch, y)
    with torch.no_grad():
        c1, c2 = agent.critic(batch.obs, batch.action)
    torch.testing.assert_close(loss, (c1 - y).pow(2).mean() + (c2 - y).pow(2).mean())


@pytest.mark.parametrize("compiled", [False, True])
def test_actor_and_targets_step_every_policy_delay_updates(compiled: bool) -> None:
    agent = TD3(OBS, ACT, BOUND, small_cfg(policy_delay=3, compile=compiled), seed=4)
    actor_moves, target_moves, critic_moves, losses = [], [], [], []
    for i in range(6):
        a, t, c = params(agent.actor), params(agent.actor_target), params(agent.critic)
        losses.append(agent.update(random_batch(seed=i), 100))
        actor_moves.append(moved(a, agent.actor))
        target_moves.append(moved(t, agent.actor_target))
        critic_moves.append(moved(c, agent.critic))
    # Counted as Fujimoto et al. and SB3 count: the actor's first step is the delay-th update.
    assert actor_moves == [False, False, True, False, False, True]
    assert target_moves == actor_moves
    assert all(critic_moves)
    # An update without an actor step reports the actor's last loss again (0 before any).
    assert float(losses[0]["actor_loss"]) == 0.0
    assert torch.equal(losses[3]["actor_loss"], losses[2]["actor_loss"])
    assert not torch.equal(losses[5]["actor_loss"], losses[2]["actor_loss"])


def test_checkpoint_between_delayed_steps_resumes_exactly() -> None:
    a = TD3(OBS, ACT, BOUND, small_cfg(), seed=5)
    for i in range(3):  # the next update is one without an actor step
        a.update(random_batch(seed=i), 100)
    f = io.BytesIO()
    torch.save(a.state_dict(), f)
    b = TD3(OBS, ACT, BOUND, small_cfg(), seed=6)
    b.load_state_dict(torch.load(io.BytesIO(f.getvalue()), weights_only=True))
    for i in range(3, 6):
        ma, mb = a.update(random_batch(seed=i), 100), b.update(random_batch(seed=i), 100)
        assert all(torch.equal(ma[k], mb[k]) for k in ma)
    assert all(torch.equal(x, y) for x, y in zip(params(a.actor), params(b.actor), strict=True))
    assert all(torch.equal(x, y)
               for x, y in zip(params(a.critic_target), params(b.critic_target), strict=True))


def test_no_smoothing_draws_no_noise() -> None:
    # Without smoothing the update draws nothing from the generator (as DDPG's never does),
    # so exploration noise after an update is the same as without it.
    a = TD3(OBS, ACT, BOUND, small_cfg(target_policy_noise=0.0), seed=7)
    b = TD3(OBS, ACT, BOUND, small_cfg(target_policy_noise=0.0), seed=7)
    a.update(random_batch(), 100)
    obs = torch.zeros(4, OBS)
    noise_a = a.actor_action(obs) - a.actor_action(obs, explore=False)
    noise_b = b.actor_action(obs) - b.actor_action(obs, explore=False)
    torch.testing.assert_close(noise_a, noise_b)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"policy_delay": 0}, "algo.policy_delay: must be an int >= 1, got 0"),
        ({"target_policy_noise": -0.1}, "algo.target_policy_noise: must be >= 0, got -0.1"),
        ({"target_noise_clip": -1.0}, "algo.target_noise_clip: must be >= 0, got -1.0"),
        ({"noise": "ou"}, "algo.noise: must be one of uniform, gaussian, got 'ou'"),
    ],
)
def test_config_validation_names_the_key(override: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TD3(OBS, ACT, BOUND, small_cfg(**override))


class Shift:
    """An action transform (Eg-ac's hook): a = μ.detach() cuts the actor's gradient."""

    def inputs(self, batch: Batch, global_step: int) -> tuple[Tensor]:
        return (batch.action,)

    def __call__(self, obs: Tensor, mu: Tensor, c: Tensor) -> Tensor:
        return mu.detach() + 0.0 * c


def test_the_action_transform_hook_reaches_td3s_actor_loss() -> None:
    agent = TD3(OBS, ACT, BOUND, small_cfg(), seed=8, action_transform=Shift())
    before = params(agent.actor)
    agent.update(random_batch(), 100)
    assert not moved(before, agent.actor)  # the transform cut every actor gradient
