from __future__ import annotations

import math

import pytest
import torch
from torch import nn
from torch.distributions import AffineTransform, Normal, TanhTransform, TransformedDistribution

from egac.nets import Actor, Critic, SquashedGaussianActor, TwinCritic

OBS, ACT = 9, 3


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def test_actor_output_stays_within_the_action_bound_for_huge_inputs() -> None:
    actor = Actor(OBS, ACT, hidden=(32, 32, 32), action_bound=0.05).eval()
    obs = torch.randn(512, OBS) * 1e8
    mu = actor(obs)
    assert mu.shape == (512, ACT)
    assert mu.abs().max() <= 0.05
    assert mu.abs().max() > 0.049  # saturated, not merely small
    assert actor(torch.randn(64, OBS)).abs().max() < 0.05


def test_critic_output_stays_within_q_bound_and_is_near_identity_inside() -> None:
    bounded = Critic(OBS, ACT, (32, 32), (32, 32), (32,), dropout=0.0, q_bound=10.0)
    unbounded = Critic(OBS, ACT, (32, 32), (32, 32), (32,), dropout=0.0, q_bound=None)
    unbounded.load_state_dict(bounded.state_dict())
    obs, act = torch.randn(512, OBS) * 1e6, torch.randn(512, ACT) * 1e6
    assert unbounded(obs, act).abs().max() > 10  # the bound is what keeps it inside
    q = bounded(obs, act)
    assert q.shape == (512,)
    assert q.abs().max() <= 10.0
    small_obs, small_act = torch.randn(64, OBS) * 0.1, torch.randn(64, ACT) * 0.1
    raw = unbounded(small_obs, small_act)
    assert raw.abs().max() < 1.0
    assert torch.allclose(bounded(small_obs, small_act), raw, rtol=1e-2, atol=0.0)


@pytest.mark.parametrize("net", ["actor", "critic", "gaussian"])
def test_networks_see_observations_in_units_of_obs_scale(net: str) -> None:
    act = torch.rand(16, ACT) * 0.1 - 0.05

    def make(scale: float) -> nn.Module:
        torch.manual_seed(1)
        if net == "actor":
            return Actor(OBS, ACT, (32,), obs_scale=scale)
        if net == "critic":
            return Critic(OBS, ACT, (32,), (32,), (32,), obs_scale=scale)
        return SquashedGaussianActor(OBS, ACT, (32,), obs_scale=scale)

    def run(module: nn.Module, obs: torch.Tensor):
        if net == "critic":
            return module(obs, act)
        return module.dist_params(obs) if net == "gaussian" else module(obs)

    obs = torch.randn(16, OBS) * 0.1
    torch.testing.assert_close(run(make(0.1), obs), run(make(1.0), obs / 0.1))


@pytest.mark.parametrize("net", ["actor", "critic", "gaussian"])
def test_dropout_is_active_in_train_mode_and_off_in_eval_mode(net: str) -> None:
    obs, act = torch.randn(16, OBS), torch.randn(16, ACT) * 0.05
    if net == "actor":
        module: nn.Module = Actor(OBS, ACT, hidden=(64, 64, 64), dropout=0.5)

        def run() -> torch.Tensor:
            return module(obs)
    elif net == "critic":
        module = Critic(OBS, ACT, (64, 64), (64, 64), (64,), dropout=0.5)

        def run() -> torch.Tensor:
            return module(obs, act)
    else:
        module = SquashedGaussianActor(OBS, ACT, hidden=(64, 64), dropout=0.5)

        def run() -> torch.Tensor:
            return module(obs, deterministic=True)[0]

    module.train()
    assert not torch.equal(run(), run())
    module.eval()
    assert torch.equal(run(), run())
    n_dropout = sum(isinstance(m, nn.Dropout) for m in module.modules())
    n_hidden = sum(isinstance(m, nn.Linear) for m in module.modules()) - (
        2 if net == "gaussian" else 1)
    assert n_dropout == n_hidden  # one dropout after every hidden layer


def test_critic_processes_state_and_action_apart_before_the_join() -> None:
    critic = Critic(OBS, ACT, state_hidden=(256, 256), action_hidden=(256, 256),
                    joint_hidden=(256,), dropout=0.0)
    # Layout (Fig. 5): each input passes 3 hidden layers, 2 of its own and 1 shared.
    def linears(m: nn.Module) -> list[nn.Linear]:
        return [x for x in m.modules() if isinstance(x, nn.Linear)]

    assert [x.in_features for x in linears(critic.state_branch)] == [OBS, 256]
    assert [x.in_features for x in linears(critic.action_branch)] == [ACT, 256]
    assert [x.in_features for x in linears(critic.joint)] == [512]

    # Wiring: what enters the join is [f(s), g(a)], the first half blind to a, the second to s.
    seen: list[torch.Tensor] = []
    critic.joint.register_forward_hook(lambda _m, inp, _out: seen.append(inp[0]))
    obs = torch.randn(1, OBS, requires_grad=True)
    act = torch.randn(1, ACT, requires_grad=True)
    critic(obs, act)
    h = seen[0][0]

    def jac_norms(k: int) -> tuple[float, float]:
        g_obs, g_act = torch.autograd.grad(h[k], (obs, act), retain_graph=True)
        return g_obs.norm().item(), g_act.norm().item()

    state_part = [jac_norms(k) for k in range(0, 256, 17)]
    action_part = [jac_norms(k) for k in range(256, 512, 17)]
    assert all(ga == 0.0 for _, ga in state_part) and any(go > 0 for go, _ in state_part)
    assert all(go == 0.0 for go, _ in action_part) and any(ga > 0 for _, ga in action_part)
    # And the output depends on both jointly: ∂²Q/∂s∂a is not zero.
    q = critic(obs, act).sum()
    (g_act,) = torch.autograd.grad(q, act, create_graph=True)
    (g_sa,) = torch.autograd.grad(g_act.sum(), obs)
    assert g_sa.abs().max() > 0


def test_critic_requires_a_joint_layer() -> None:
    with pytest.raises(ValueError, match="joint_hidden"):
        Critic(OBS, ACT, joint_hidden=())


def test_twin_critic_has_two_independent_critics() -> None:
    twin = TwinCritic(OBS, ACT, (32,), (32,), (32,))
    q1, q2 = twin(torch.randn(8, OBS), torch.randn(8, ACT))
    assert q1.shape == q2.shape == (8,)
    assert not torch.equal(q1, q2)
    p1, p2 = set(map(id, twin.q1.parameters())), set(map(id, twin.q2.parameters()))
    assert not p1 & p2


def _gaussian_actor(act_dim: int, bound: float) -> SquashedGaussianActor:
    return SquashedGaussianActor(OBS, act_dim, hidden=(32, 32), action_bound=bound).double()


def test_squashed_gaussian_log_prob_equals_torch_distributions_change_of_variables() -> None:
    actor = _gaussian_actor(ACT, 0.05)
    obs = torch.randn(256, OBS, dtype=torch.float64)
    gen = torch.Generator().manual_seed(1)
    action, log_prob = actor(obs, generator=gen)
    assert action.shape == (256, ACT) and log_prob.shape == (256,)
    assert action.abs().max() < 0.05
    mean, log_std = actor.dist_params(obs)
    reference = TransformedDistribution(
        Normal(mean, log_std.exp()), [TanhTransform(), AffineTransform(0.0, 0.05)])
    expected = reference.log_prob(action).sum(-1)
    torch.testing.assert_close(log_prob, expected, rtol=1e-6, atol=1e-6)


def test_squashed_gaussian_density_matches_a_monte_carlo_histogram() -> None:
    bound = 0.05
    actor = _gaussian_actor(1, bound)
    with torch.no_grad():  # u ~ N(0.4, 1) for every obs: wide enough to bend through tanh
        actor.mean.weight.zero_()
        actor.mean.bias.fill_(0.4)
        actor.log_std.weight.zero_()
        actor.log_std.bias.fill_(math.atanh(2 * 5 / 7 - 1))  # log σ = 0 in [-5, 2]
    obs = torch.randn(1, OBS, dtype=torch.float64).expand(200_000, OBS)
    gen = torch.Generator().manual_seed(2)
    with torch.no_grad():
        action, log_prob = actor(obs, generator=gen)
    a, density = action[:, 0], log_prob.exp()
    edges = torch.linspace(-bound, bound, 41, dtype=torch.float64)
    width = edges[1] - edges[0]
    which = torch.bucketize(a, edges[1:-1])
    counts = torch.bincount(which, minlength=40).double()
    empirical = counts / (a.numel() * width)
    model = torch.bincount(which, weights=density, minlength=40) / counts.clamp(min=1)
    inner = slice(2, 38)  # the edge bins hold the integrable spikes at ±b
    rel = (empirical[inner] - model[inner]).abs() / model[inner]
    assert rel.max() < 0.1  # a log-prob without the log b term would be off by 1/b = 20


def test_squashed_gaussian_deterministic_mode_is_scaled_tanh_of_the_mean() -> None:
    actor = _gaussian_actor(ACT, 0.05)
    obs = torch.randn(32, OBS, dtype=torch.float64)
    action, log_prob = actor(obs, deterministic=True)
    mean, log_std = actor.dist_params(obs)
    torch.testing.assert_close(action, 0.05 * torch.tanh(mean))
    assert torch.equal(actor(obs, deterministic=True)[0], action)
    # Stochastic samples differ from it; their log-density is finite even when saturated.
    sample, _ = actor(obs)
    assert not torch.equal(sample, action)
    huge, lp = actor(obs * 1e6)
    assert torch.isfinite(lp).all() and huge.abs().max() <= 0.05
    assert math.isfinite(log_prob.sum().item()) and log_std.shape == (32, ACT)


@pytest.mark.parametrize("deterministic", [True, False])
def test_acting_paths_are_the_eval_forward_bit_for_bit_with_dropout_on(deterministic) -> None:
    """``act`` skips the module calls and mode switches, not a single rounding: the same
    action as the eval-mode forward (same noise draw), and the modules' mode untouched."""
    torch.manual_seed(0)
    gauss = SquashedGaussianActor(OBS, ACT, hidden=(32, 32, 32), dropout=0.5,
                                  action_bound=0.05, obs_scale=2.0).train()
    det = Actor(OBS, ACT, hidden=(32, 32, 32), dropout=0.5, action_bound=0.05,
                obs_scale=2.0).train()
    obs = torch.randn(16, OBS)
    acted = gauss.act(obs, deterministic, torch.Generator().manual_seed(3))
    acted_mu = det.act(obs)
    assert gauss.training and det.training
    with torch.no_grad():
        expected, _ = gauss.eval()(obs, deterministic, torch.Generator().manual_seed(3))
        expected_mu = det.eval()(obs)
    assert torch.equal(acted, expected) and torch.equal(acted_mu, expected_mu)
    assert acted.shape == (16, ACT) and acted.abs().max() <= 0.05
    if not deterministic:  # a sample, not the mean
        assert not torch.equal(acted, gauss.act(obs, True))
