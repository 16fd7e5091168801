from __future__ import annotations

import io
import math
from typing import Any

import pytest
import torch
from test_ddpg import ACT, BOUND, OBS, params, random_batch, reach_bandit
from test_ddpg import small_cfg as ddpg_small_cfg

from egac.algos import SAC, DDPGConfig, SACConfig
from egac.algos.sac import compute_loss_ent_coef, compute_q_target
from egac.buffer import Batch

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def small_cfg(**kw: Any) -> SACConfig:
    return ddpg_small_cfg(SACConfig, **kw)


def test_update_reports_losses_and_entropy_coefficient_detached() -> None:
    tuned = SAC(OBS, ACT, BOUND, small_cfg()).update(random_batch(), 100)
    assert set(tuned) == {"critic_loss", "actor_loss", "ent_coef", "ent_coef_loss"}
    assert all(v.shape == () and not v.requires_grad for v in tuned.values())
    fixed = SAC(OBS, ACT, BOUND, small_cfg(ent_coef=0.2)).update(random_batch(), 100)
    assert set(fixed) == {"critic_loss", "actor_loss", "ent_coef"}
    torch.testing.assert_close(fixed["ent_coef"], torch.tensor(0.2))


def test_update_lowers_critic_loss_on_a_fixed_batch() -> None:
    agent = SAC(OBS, ACT, BOUND, small_cfg(ent_coef=0.01), seed=1)
    batch = random_batch()
    losses = [agent.update(batch, 100)["critic_loss"] for _ in range(150)]
    assert losses[-1] < 0.25 * losses[0]  # a' ~ π(s') keeps the soft target noisy


def test_target_critics_move_by_exactly_tau_and_there_is_no_target_policy() -> None:
    tau = 0.25
    agent = SAC(OBS, ACT, BOUND, small_cfg(tau=tau), seed=2)
    assert not hasattr(agent, "actor_target")
    for _ in range(3):
        agent.update(random_batch(seed=3), 100)
    before = params(agent.critic_target)
    agent.update(random_batch(seed=4), 100)
    online, after = params(agent.critic), params(agent.critic_target)
    assert any(not torch.allclose(o, b) for o, b in zip(online, before, strict=True))
    for b, o, a in zip(before, online, after, strict=True):
        torch.testing.assert_close(a, b + tau * (o - b), rtol=0, atol=1e-7)


def test_soft_td_target_stops_bootstrap_on_termination_but_not_on_truncation() -> None:
    agent = SAC(OBS, ACT, BOUND, small_cfg(gamma=0.9, ent_coef=0.5), seed=3)
    g = torch.Generator().manual_seed(5)
    batch = Batch(
        obs=torch.randn(3, OBS, generator=g),
        action=torch.zeros(3, ACT),
        reward=torch.tensor([0.3, -0.2, 0.1]),
        next_obs=torch.randn(3, OBS, generator=g),  # true final observations
        terminated=torch.tensor([1.0, 0.0, 0.0]),  # row 1: truncated, stored as not terminated
    )
    alpha = torch.tensor(0.5)
    state = agent.generator.get_state()
    y = compute_q_target(agent.actor, agent.critic_target, batch, 0.9, alpha,
                         ACT * math.log(BOUND), agent.generator)
    agent.generator.set_state(state)
    with torch.no_grad():
        a_next, logp_next = agent.actor(batch.next_obs, generator=agent.generator)
        q1, q2 = agent.critic_target(batch.next_obs, a_next)
    soft = torch.minimum(q1, q2) - 0.5 * (logp_next + ACT * math.log(BOUND))
    assert y[0] == 0.3
    torch.testing.assert_close(y[1:], batch.reward[1:] + 0.9 * soft[1:])
    assert soft[1:].abs().min() > 1e-3


@pytest.mark.parametrize(("target_entropy", "alpha_rises"), [(5.0, True), (-50.0, False)])
def test_entropy_coefficient_moves_toward_the_entropy_target(
    target_entropy: float, alpha_rises: bool
) -> None:
    agent = SAC(OBS, ACT, BOUND, small_cfg(target_entropy=target_entropy, ent_coef_init=0.1))
    for i in range(20):
        alpha = agent.update(random_batch(seed=i), 100)["ent_coef"]
    assert (alpha > 0.1) == alpha_rises


def test_default_target_entropy_is_minus_act_dim_in_the_normalised_action_space() -> None:
    # A fresh policy (σ ≈ 0.2 in u) has entropy ≈ −0.3 in [−1, 1]³, above −3: α must fall.
    # Measured on the raw (−0.05, 0.05)³ scale it would be ≈ −9.3, and α would rise.
    agent = SAC(OBS, ACT, BOUND, small_cfg())
    assert agent.target_entropy == -3.0
    for i in range(20):
        alpha = agent.update(random_batch(seed=i), 100)["ent_coef"]
    assert alpha < 1.0


def test_ent_coef_loss_is_minus_log_alpha_times_entropy_gap() -> None:
    log_alpha = torch.tensor(0.3, requires_grad=True)
    log_prob = torch.tensor([1.0, -2.0, 0.5])
    loss = compute_loss_ent_coef(log_alpha, log_prob, -3.0)
    torch.testing.assert_close(loss, -(0.3 * (log_prob - 3.0)).mean())
    (grad,) = torch.autograd.grad(loss, log_alpha)
    assert grad > 0  # entropy −E[log π] = 0.17 > −3: descending on log α lowers α


def test_act_samples_within_bounds_and_is_deterministic_when_not_exploring() -> None:
    agent = SAC(OBS, ACT, BOUND, small_cfg(learning_starts=32), seed=4)
    obs = 0.1 * torch.randn(512, OBS)  # the ARA's scale; obs_scale makes it O(1) inside
    sampled = agent.act(obs, 100)
    # tanh may round to ±1 in float32: the action space is the closed box [−b, b].
    assert sampled.shape == (512, ACT) and sampled.abs().max() <= BOUND
    agent.update(random_batch(), 100)  # leaves the actor in train mode
    greedy = agent.act(obs, 100, explore=False)  # the eval forward, without a mode switch
    assert agent.actor.training
    with torch.no_grad():
        mean, _ = agent.actor.eval().dist_params(obs)
    torch.testing.assert_close(greedy, BOUND * torch.tanh(mean))
    assert not torch.equal(sampled, greedy)
    warm = agent.act(obs, 10)  # before learning_starts: uniform on [−b, b]
    assert abs(warm.std().item() - BOUND / 3**0.5) < 3e-3
    again = SAC(OBS, ACT, BOUND, small_cfg(learning_starts=32), seed=4)
    assert torch.equal(again.act(obs, 100), sampled)  # the seed fixes weights and samples


def test_state_dict_round_trip_reproduces_the_next_update_exactly() -> None:
    a = SAC(OBS, ACT, BOUND, small_cfg(dropout=0.2), seed=5)
    for i in range(3):
        a.update(random_batch(seed=i), 100)
    f = io.BytesIO()
    torch.save(a.state_dict(), f)
    f.seek(0)
    b = SAC(OBS, ACT, BOUND, small_cfg(dropout=0.2), seed=6)
    b.load_state_dict(torch.load(f))

    batch, obs = random_batch(seed=9), torch.randn(4, OBS)
    results = []
    for agent in (a, b):
        torch.manual_seed(11)
        m = agent.update(batch, 200)
        results.append((m, agent.act(obs, 200), params(agent.actor) + params(agent.critic)
                        + params(agent.critic_target) + [agent.log_ent_coef.detach().clone()]))
    (ma, act_a, pa), (mb, act_b, pb) = results
    assert all(torch.equal(ma[k], mb[k]) for k in ma)
    assert torch.equal(act_a, act_b)
    assert all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True))


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"lr_actor": -1}, "algo.lr_actor: must be > 0, got -1"),
        ({"lr_ent_coef": 0.0}, "algo.lr_ent_coef: must be > 0, got 0.0"),
        ({"gamma": -0.1}, r"algo.gamma: must be in \[0, 1\], got -0.1"),
        ({"tau": 2.0}, r"algo.tau: must be in \(0, 1\], got 2.0"),
        ({"ent_coef": "fixed"}, "algo.ent_coef: must be 'auto' or a number > 0, got 'fixed'"),
        ({"ent_coef": -0.1}, "algo.ent_coef: must be 'auto' or a number > 0, got -0.1"),
        ({"ent_coef_init": 0.0}, "algo.ent_coef_init: must be > 0, got 0.0"),
        ({"target_entropy": "high"}, "algo.target_entropy: must be 'auto' or a number"),
        ({"dropout": -0.5}, r"algo.dropout: must be in \[0, 1\), got -0.5"),
        ({"critic_state_hidden": [0]}, "algo.critic_state_hidden: must be a list"),
    ],
)
def test_config_validation_names_the_key(override: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        small_cfg(**override).validate()
    with pytest.raises(ValueError, match=message):
        SAC(OBS, ACT, BOUND, small_cfg(**override))


def test_default_config_is_valid() -> None:
    cfg = SACConfig()
    cfg.validate()
    assert (cfg.lr_actor, cfg.gamma, cfg.batch_size, cfg.ent_coef) == (1e-3, 0.99, 100, "auto")
    # Not SB3's α = 1: Eq. 35's rewards are tenths of a metre per step (README "Learning on
    # the ARA task"); the warm-up and input scale are DDPG's.
    assert cfg.ent_coef_init == 0.1
    assert (cfg.learning_starts, cfg.obs_scale) == (DDPGConfig().learning_starts,
                                                    DDPGConfig().obs_scale)


def test_sac_beats_a_random_policy_on_a_reach_the_target_bandit() -> None:
    """One-step task as in test_ddpg. α starts at 0.01: with rewards of a few centimetres,
    SB3's α = 1 start makes the entropy bonus dominate for thousands of updates."""
    torch.manual_seed(0)
    cfg = small_cfg(actor_hidden=[64, 64], critic_state_hidden=[64], critic_action_hidden=[64],
                    critic_joint_hidden=[64], ent_coef_init=0.01, batch_size=100,
                    learning_starts=100, buffer_size=10_000)
    agent = SAC(3, 3, BOUND, cfg, seed=0)
    trained, random = reach_bandit(agent, cfg)
    assert trained < 0.5 * random
