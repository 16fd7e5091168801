from __future__ import annotations

import io
from typing import Any

import pytest
import torch
from torch import Tensor, nn

from egac.algos import DDPG, DDPGConfig
from egac.algos.td3 import compute_loss_pi, compute_loss_q, compute_q_target
from egac.buffer import Batch, ReplayBuffer

OBS, ACT, BOUND = 9, 3, 0.05


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def small_cfg(cls: type[DDPGConfig] = DDPGConfig, **kw: Any) -> Any:
    """Small networks and buffer for fast learner tests (DDPG's, or another learner's
    config class: test_td3 and test_sac use it too)."""
    base: dict[str, Any] = dict(actor_hidden=[32, 32], critic_state_hidden=[32],
                                critic_action_hidden=[32], critic_joint_hidden=[32],
                                batch_size=32, learning_starts=32, buffer_size=1000,
                                compile=False)
    return cls(**{**base, **kw})


def random_batch(n: int = 64, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, OBS, generator=g),
        action=(torch.rand(n, ACT, generator=g) * 2 - 1) * BOUND,
        reward=-torch.rand(n, generator=g),
        next_obs=torch.randn(n, OBS, generator=g),
        terminated=(torch.rand(n, generator=g) < 0.3).float(),
    )


def params(module: nn.Module) -> list[Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def test_update_returns_detached_scalar_losses() -> None:
    metrics = DDPG(OBS, ACT, BOUND, small_cfg()).update(random_batch(), 100)
    assert set(metrics) == {"critic_loss", "actor_loss"}
    assert all(v.shape == () and not v.requires_grad for v in metrics.values())


def test_update_lowers_critic_loss_on_a_fixed_batch() -> None:
    agent = DDPG(OBS, ACT, BOUND, small_cfg(dropout=0.0), seed=1)
    batch = random_batch()
    losses = [agent.update(batch, 100)["critic_loss"] for _ in range(150)]
    assert losses[-1] < 0.1 * losses[0]


def test_target_networks_move_by_exactly_tau_toward_the_online_networks() -> None:
    tau = 0.25
    agent = DDPG(OBS, ACT, BOUND, small_cfg(tau=tau, dropout=0.0), seed=2)
    for _ in range(3):  # targets and online networks differ from here on
        agent.update(random_batch(seed=3), 100)
    before = params(agent.actor_target) + params(agent.critic_target)
    agent.update(random_batch(seed=4), 100)
    online = params(agent.actor) + params(agent.critic)
    after = params(agent.actor_target) + params(agent.critic_target)
    assert any(not torch.allclose(o, b) for o, b in zip(online, before, strict=True))
    for b, o, a in zip(before, online, after, strict=True):
        torch.testing.assert_close(a, b + tau * (o - b), rtol=0, atol=1e-7)


def test_td_target_stops_bootstrap_on_termination_but_not_on_truncation() -> None:
    agent = DDPG(OBS, ACT, BOUND, small_cfg(gamma=0.9), seed=3)
    g = torch.Generator().manual_seed(5)
    final_obs = torch.randn(3, OBS, generator=g)  # the true s_{i+1} of each transition
    batch = Batch(
        obs=torch.randn(3, OBS, generator=g),
        action=torch.zeros(3, ACT),
        reward=torch.tensor([0.3, -0.2, 0.1]),
        next_obs=final_obs,
        # row 0 reached the target; row 1 was cut at Γ (stored as not terminated); row 2 ran on
        terminated=torch.tensor([1.0, 0.0, 0.0]),
    )
    y = compute_q_target(agent.actor_target, agent.critic_target, batch, 0.9)
    with torch.no_grad():
        q_next = agent.critic_target(final_obs, agent.actor_target(final_obs))
        q_here = agent.critic_target(batch.obs, agent.actor_target(batch.obs))
    assert q_next[1:].abs().min() > 1e-4  # so that the bootstrap is visible
    assert y[0] == 0.3  # exactly r: no γQ' term at all
    torch.testing.assert_close(y[1:], batch.reward[1:] + 0.9 * q_next[1:])
    assert not torch.allclose(y[1:], batch.reward[1:] + 0.9 * q_here[1:])  # Eq. 6 uses s_{i+1}
    agent.critic.eval()  # dropout off, so both sides see the same network
    loss = compute_loss_q(agent.critic, batch, y)
    torch.testing.assert_close(loss, (agent.critic(batch.obs, batch.action) - y).pow(2).mean())


def test_buffer_and_td_target_carry_termination_through_unchanged() -> None:
    buf = ReplayBuffer(4, OBS, ACT)
    buf.add(torch.zeros(2, OBS), torch.zeros(2, ACT), torch.tensor([1.0, 2.0]),
            torch.ones(2, OBS), torch.tensor([True, False]))
    agent = DDPG(OBS, ACT, BOUND, small_cfg())
    batch = buf.sample(2)
    y = compute_q_target(agent.actor_target, agent.critic_target, batch, 0.99)
    with torch.no_grad():
        q = agent.critic_target(torch.ones(1, OBS), agent.actor_target(torch.ones(1, OBS)))
    expected = torch.where(batch.terminated.bool(), batch.reward, batch.reward + 0.99 * q)
    torch.testing.assert_close(y, expected)


class Shift:
    """An ActionTransform that stands in for Eg-ac's ARC: a = 0.7μ + 0.3·c(s)."""

    def __init__(self, detach: bool = False) -> None:
        self.steps: list[int] = []
        self.detach = detach

    def inputs(self, batch: Batch, global_step: int) -> tuple[Tensor] | None:
        self.steps.append(global_step)
        return (torch.tanh(batch.obs[:, :ACT]) * BOUND,)

    def __call__(self, o: Tensor, mu: Tensor, c: Tensor) -> Tensor:
        if self.detach:
            return mu.detach()  # cuts the actor's gradient: the actor must then not move
        return 0.7 * mu + 0.3 * c


def test_actor_loss_differentiates_through_the_action_transform() -> None:
    agent = DDPG(OBS, ACT, BOUND, small_cfg(dropout=0.0), seed=4)
    batch = random_batch()
    obs, shift = batch.obs, Shift()
    tin = shift.inputs(batch, 123)
    loss = compute_loss_pi(agent.actor, agent.critic, obs, shift, tin)
    with torch.no_grad():
        expected = -agent.critic(obs, shift(obs, agent.actor(obs), *tin)).mean()
    torch.testing.assert_close(loss, expected)
    grads = torch.autograd.grad(loss, list(agent.actor.parameters()))
    plain = torch.autograd.grad(compute_loss_pi(agent.actor, agent.critic, obs),
                                list(agent.actor.parameters()))
    assert all(g.abs().sum() > 0 for g in grads)
    # The chain rule through a = 0.7μ + c scales ∂L/∂μ by 0.7 (Eq. 8 through the blend).
    assert not torch.allclose(grads[-1], plain[-1])
    # No inputs (the guide is off): exactly the plain loss.
    torch.testing.assert_close(compute_loss_pi(agent.actor, agent.critic, obs, shift, None),
                               compute_loss_pi(agent.actor, agent.critic, obs))


@pytest.mark.parametrize("compiled", [False, True])
def test_update_uses_action_transform_for_the_actor_loss_only(compiled: bool) -> None:
    shift = Shift(detach=True)
    agent = DDPG(OBS, ACT, BOUND, small_cfg(dropout=0.0, compile=compiled),
                 action_transform=shift)
    actor_before, critic_before = params(agent.actor), params(agent.critic)
    agent.update(random_batch(), 777)
    assert shift.steps == [777]  # once per update; not in the TD target (Eq. 6: μ' alone)
    assert all(torch.equal(a, b) for a, b in zip(params(agent.actor), actor_before, strict=True))
    assert any(not torch.equal(a, b)
               for a, b in zip(params(agent.critic), critic_before, strict=True))
    if compiled:
        assert agent.compile_seconds is not None  # the compiled graph ran, no fallback


@pytest.mark.parametrize("noise", ["uniform", "gaussian"])
def test_exploration_noise_has_the_configured_scale_and_actions_are_clipped(noise: str) -> None:
    agent = DDPG(OBS, ACT, BOUND, small_cfg(noise=noise, noise_scale=0.002))
    obs = torch.randn(4096, OBS)
    mu = agent.actor_action(obs, explore=False)
    diff = agent.actor_action(obs) - mu
    if noise == "uniform":  # g(t) ∈ (−0.002, 0.002), setting 7
        assert diff.abs().max() <= 0.002 + 1e-7
        assert diff.abs().max() > 0.0019
        assert abs(diff.std().item() - 0.002 / 3**0.5) < 1e-4
    else:
        assert abs(diff.std().item() - 0.002) < 1e-4
    loud = DDPG(OBS, ACT, BOUND, small_cfg(noise=noise, noise_scale=1.0))
    a = loud.actor_action(obs)
    assert a.abs().max() == BOUND


def test_act_explores_uniformly_before_learning_starts_then_uses_the_actor() -> None:
    agent = DDPG(OBS, ACT, BOUND, small_cfg(learning_starts=100))
    obs = torch.randn(2048, OBS)
    warm = agent.act(obs, global_step=99)
    assert warm.abs().max() <= BOUND
    assert abs(warm.std().item() - BOUND / 3**0.5) < 2e-3  # uniform on [−b, b]
    mu = agent.actor_action(obs, explore=False)
    assert (agent.act(obs, 100) - mu).abs().max() <= 0.002 + 1e-7
    torch.testing.assert_close(agent.act(obs, 0, explore=False), mu)


def test_networks_act_in_eval_mode_update_in_train_mode_and_targets_stay_in_eval() -> None:
    agent = DDPG(OBS, ACT, BOUND, small_cfg(dropout=0.5))
    modes: dict[str, set[bool]] = {}
    for name in ("actor", "critic", "actor_target", "critic_target"):
        net = getattr(agent, name)
        modes[name] = set()
        net.register_forward_hook(lambda m, _i, _o, n=name: modes[n].add(m.training))
    agent.update(random_batch(), 100)
    assert modes == {"actor": {True}, "critic": {True}, "actor_target": {False},
                     "critic_target": {False}}
    # Acting is the eval-mode forward (dropout off), bit for bit, without a mode switch.
    obs = torch.randn(8, OBS)
    acted = agent.act(obs, 100, explore=False)
    assert torch.equal(acted, agent.act(obs, 100, explore=False))
    agent.actor.eval()
    with torch.no_grad():
        assert torch.equal(acted, agent.actor(obs))


def test_state_dict_round_trip_reproduces_the_next_update_exactly() -> None:
    a = DDPG(OBS, ACT, BOUND, small_cfg(), seed=5)
    for i in range(3):
        a.update(random_batch(seed=i), 100)
    a.actor_action(torch.randn(4, OBS))  # advance the noise generator
    f = io.BytesIO()
    torch.save(a.state_dict(), f)
    f.seek(0)
    b = DDPG(OBS, ACT, BOUND, small_cfg(), seed=6)
    b.load_state_dict(torch.load(f))

    batch, obs = random_batch(seed=9), torch.randn(4, OBS)
    results = []
    for agent in (a, b):
        torch.manual_seed(11)  # dropout's RNG, which the trainer checkpoints
        m = agent.update(batch, 200)
        results.append((m, agent.actor_action(obs), params(agent.actor) + params(agent.critic)
                        + params(agent.actor_target) + params(agent.critic_target)))
    (ma, act_a, pa), (mb, act_b, pb) = results
    assert all(torch.equal(ma[k], mb[k]) for k in ma)
    assert torch.equal(act_a, act_b)
    assert all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True))


def test_seed_alone_fixes_the_initial_networks_and_leaves_the_global_rng_alone() -> None:
    torch.manual_seed(0)
    first = params(DDPG(OBS, ACT, BOUND, small_cfg(), seed=7).actor)
    state = torch.get_rng_state()
    torch.manual_seed(1)
    second = params(DDPG(OBS, ACT, BOUND, small_cfg(), seed=7).actor)
    other = params(DDPG(OBS, ACT, BOUND, small_cfg(), seed=8).actor)
    assert all(torch.equal(x, y) for x, y in zip(first, second, strict=True))
    assert not torch.equal(first[0], other[0])
    torch.manual_seed(0)
    DDPG(OBS, ACT, BOUND, small_cfg(), seed=7)
    assert torch.equal(torch.get_rng_state(), state)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"lr_actor": -1}, "algo.lr_actor: must be > 0, got -1"),
        ({"lr_critic": 0.0}, "algo.lr_critic: must be > 0, got 0.0"),
        ({"gamma": 1.5}, r"algo.gamma: must be in \[0, 1\], got 1.5"),
        ({"tau": 0.0}, r"algo.tau: must be in \(0, 1\], got 0.0"),
        ({"batch_size": 0}, "algo.batch_size: must be an int >= 1, got 0"),
        ({"buffer_size": 10}, r"algo.buffer_size: must be >= batch_size \(32\), got 10"),
        ({"learning_starts": 5}, r"algo.learning_starts: must be >= batch_size \(32\)"),
        ({"dropout": 1.0}, r"algo.dropout: must be in \[0, 1\), got 1.0"),
        ({"noise": "ou"}, "algo.noise: must be one of uniform, gaussian, got 'ou'"),
        ({"noise_scale": -0.1}, "algo.noise_scale: must be >= 0, got -0.1"),
        ({"q_bound": 0.0}, "algo.q_bound: must be > 0 or null, got 0.0"),
        ({"actor_hidden": [32, 0]}, r"algo.actor_hidden: must be a list .* got \[32, 0\]"),
        ({"critic_joint_hidden": []}, "algo.critic_joint_hidden: must be a list of at least 1"),
    ],
)
def test_config_validation_names_the_key(override: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        small_cfg(**override).validate()
    with pytest.raises(ValueError, match=message.replace("algo.", "learner.", 1)):
        small_cfg(**override).validate(prefix="learner")
    with pytest.raises(ValueError, match=message):
        DDPG(OBS, ACT, BOUND, small_cfg(**override))


def test_default_config_is_valid_and_follows_the_paper() -> None:
    cfg = DDPGConfig()
    cfg.validate()
    assert (cfg.lr_actor, cfg.lr_critic, cfg.gamma, cfg.batch_size) == (1e-3, 1e-3, 0.99, 100)
    assert (cfg.noise, cfg.noise_scale, cfg.q_bound) == ("uniform", 0.002, 10.0)
    # The one deliberate departure: the paper's dropout 0.5 stops the actor from learning on
    # the ARA task (README "Learning on the ARA task"), so it is opt-in.
    assert cfg.dropout == 0.0


def reach_bandit(agent: Any, cfg: Any) -> tuple[Tensor, Tensor]:
    """Train ``agent`` (3-d obs and action) 300 rounds of 16 on the one-step task of
    :func:`test_ddpg_beats_a_random_policy_on_a_reach_the_target_bandit`; its mean
    deterministic error on 2000 held-out targets and a random policy's."""
    buf = ReplayBuffer(cfg.buffer_size, 3, 3, seed=0)
    g = torch.Generator().manual_seed(1000)

    def targets(n: int) -> Tensor:
        return (torch.rand(n, 3, generator=g) * 2 - 1) * 0.8 * BOUND

    step, n = 0, 16
    for _ in range(300):
        t = targets(n)
        a = agent.act(20 * t, step)
        buf.add(20 * t, a, -(t - a).norm(dim=-1), 20 * t, torch.ones(n, dtype=torch.bool))
        step += n
        if step >= cfg.learning_starts:
            agent.update(buf.sample(cfg.batch_size), step)
    test = targets(2000)
    trained = (test - agent.act(20 * test, step, explore=False)).norm(dim=-1).mean()
    random = (test - (torch.rand(2000, 3, generator=g) * 2 - 1) * BOUND).norm(dim=-1).mean()
    return trained, random


def test_ddpg_beats_a_random_policy_on_a_reach_the_target_bandit() -> None:
    """One-step task: obs = target (scaled ×20, as a normalised observation would be),
    reward −‖target − a‖, every step terminal. The paper's action bound and noise."""
    torch.manual_seed(0)
    cfg = small_cfg(actor_hidden=[64, 64], critic_state_hidden=[64], critic_action_hidden=[64],
                    critic_joint_hidden=[64], dropout=0.0, batch_size=100,
                    learning_starts=100, buffer_size=10_000)
    agent = DDPG(3, 3, BOUND, cfg, seed=0)
    trained, random = reach_bandit(agent, cfg)
    assert trained < 0.5 * random
