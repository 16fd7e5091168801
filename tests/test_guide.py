"""The Eg-ac guide (encourager, ARC, HRLP) and the Eg-ac learner's composition with DDPG."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.egac import EgAC, EgACConfig
from egac.algos.guide import (
    ARC,
    HRLP,
    ARCConfig,
    Encourager,
    EncouragerConfig,
    HRLPConfig,
    joint_blend,
)
from egac.buffer import Batch
from egac.sim.config import EnvConfig, TargetConfig
from egac.sim.env import ARAEnv
from egac.sim.obs import TARGET_POS, arm_position, target_position, tracking_error

SMALL = {"actor_hidden": [32, 32, 32], "critic_state_hidden": [32, 32],
         "critic_action_hidden": [32, 32], "critic_joint_hidden": [32], "learning_starts": 64,
         "batch_size": 64, "compile": False}


def _obs(n=64, seed=0):
    env = ARAEnv(EnvConfig(num_envs=n), seed=seed)
    return env.reset()


def test_encourager_alone_reaches_a_static_target():
    env = ARAEnv(EnvConfig(num_envs=32, terminate_on_success=False),
                 TargetConfig(kind="static"), seed=1)
    enc = Encourager(EncouragerConfig(), 0.05)
    obs = env.reset()
    for _ in range(40):
        obs = env.step(enc(obs)).obs
    err = tracking_error(obs).norm(dim=-1)
    assert (err < 0.05).all(), err.max()


def test_encourager_is_eq12_with_difference_of_errors():
    enc = Encourager(EncouragerConfig(theta_e=[0.5, 0.05]), 0.05)
    o1 = torch.zeros(2, 9)
    o1[:, TARGET_POS] = torch.tensor([[0.02, 0.0, 0.0], [0.3, 0.0, -0.01]])
    a1 = enc(o1)  # first step: ė = 0
    torch.testing.assert_close(a1, (0.5 * tracking_error(o1)).clamp(-0.05, 0.05))
    o2 = o1.clone()
    target_position(o2)[:, 0] -= 0.01
    a2 = enc(o2)
    e2, e1 = tracking_error(o2), tracking_error(o1)
    torch.testing.assert_close(a2, (0.5 * e2 + 0.05 * (e2 - e1)).clamp(-0.05, 0.05))
    enc.reset(torch.tensor([True, False]))
    a3 = enc(o2)  # env 0 starts afresh (ė = 0); env 1 carries e(k−1) = e2 → ė = 0 too
    torch.testing.assert_close(a3, (0.5 * e2).clamp(-0.05, 0.05))


def test_eta_one_executes_the_encouragers_action():
    obs = _obs()
    p_a = arm_position(obs)
    g = torch.Generator().manual_seed(0)
    a_mu = (torch.rand(64, 3, generator=g) * 2 - 1) * 0.05
    a_e = (torch.rand(64, 3, generator=g) * 2 - 1) * 0.05
    ones = torch.ones(64, 5)
    torch.testing.assert_close(joint_blend(p_a, a_mu, a_e, ones, 0.05), a_e, atol=2e-6, rtol=0)
    torch.testing.assert_close(joint_blend(p_a, a_mu, a_e, 0 * ones, 0.05), a_mu, atol=2e-6,
                               rtol=0)


def test_partial_eta_blends_in_joint_space_not_cartesian():
    obs = _obs(n=256, seed=2)
    p_a = arm_position(obs)
    g = torch.Generator().manual_seed(1)
    a_mu = (torch.rand(256, 3, generator=g) * 2 - 1) * 0.05
    a_e = -a_mu  # opposite increments: the joint-space path bends away from the chord
    eta = torch.full((256, 5), 0.5)
    joint = joint_blend(p_a, a_mu, a_e, eta, 0.05)
    cart = 0.5 * a_mu + 0.5 * a_e
    gap = (joint - cart).norm(dim=-1)
    assert gap.max() > 1e-3  # the geometry makes them differ
    assert gap.median() > 1e-5
    # ... but both blends stay between the two commands (same magnitude scale).
    assert (joint.abs() <= 0.05).all()


def test_eta_never_exceeds_the_cap_and_is_zero_from_the_cutoff():
    arc = ARC(ARCConfig(eta_cap=0.3, cutoff_step=100), torch.device("cpu"), seed=0)
    for step in (0, 50, 99):
        eta = arc.sample(10_000, arc.cap_at(step), torch.device("cpu"), torch.float32)
        assert eta.min() >= 0.0 and eta.max() <= 0.3
        assert eta.max() > 0.29  # uniform up to the cap
    assert arc.cap_at(100) == 0.0 and arc.cap_at(10**9) == 0.0
    assert torch.equal(arc.sample(7, arc.cap_at(100), torch.device("cpu"), torch.float32),
                       torch.zeros(7, 5))
    lin = ARC(ARCConfig(eta_cap=0.3, cutoff_step=100, schedule="linear"), torch.device("cpu"), 0)
    assert lin.cap_at(0) == 0.3 and lin.cap_at(50) == pytest.approx(0.15) and lin.cap_at(100) == 0


def test_egac_act_respects_cap_and_cutoff():
    cfg = EgACConfig(**SMALL, arc=ARCConfig(eta_cap=0.2, cutoff_step=10))
    agent = EgAC(9, 3, 0.05, cfg, seed=0)
    obs = _obs(n=16)
    agent.act(obs, 5)
    m = agent.act_metrics()
    assert 0.0 < m["guide/eta_mean"].item() <= 0.2
    assert 0.0 <= m["guide/encourager_share"].item() <= 1.0
    agent.act(obs, 10)
    assert agent.act_metrics()["guide/eta_mean"].item() == 0.0


def _batch(n=64, seed=0):
    env = ARAEnv(EnvConfig(num_envs=n), seed=seed)
    obs = env.reset()
    g = torch.Generator().manual_seed(seed)
    action = (torch.rand(n, 3, generator=g) * 2 - 1) * 0.05
    out = env.step(action)
    return Batch(obs=obs, action=action, reward=out.reward, next_obs=out.final_obs,
                 terminated=out.terminated.float())


@pytest.mark.parametrize("off", ["cap_zero", "after_cutoff"])
def test_guide_off_acts_and_updates_exactly_as_ddpg(off):
    arc = ARCConfig(eta_cap=0.0) if off == "cap_zero" else ARCConfig(cutoff_step=0)
    torch.manual_seed(0)
    eg = EgAC(9, 3, 0.05, EgACConfig(**SMALL, arc=arc), seed=3)
    torch.manual_seed(0)
    dd = DDPG(9, 3, 0.05, DDPGConfig(**SMALL), seed=3)
    obs = _obs(n=8)
    for step in range(5):
        torch.manual_seed(step)  # dropout draws from the global RNG
        m1 = eg.update(_batch(seed=step), step)
        torch.manual_seed(step)
        m2 = dd.update(_batch(seed=step), step)
        assert torch.equal(m1["critic_loss"], m2["critic_loss"])
        assert torch.equal(m1["actor_loss"], m2["actor_loss"])
        assert torch.equal(eg.act(obs, 64 + step), dd.act(obs, 64 + step))
    for p1, p2 in zip(eg.ddpg.actor.parameters(), dd.actor.parameters(), strict=True):
        assert torch.equal(p1, p2)


def test_actor_loss_differentiates_through_the_blend():
    cfg = EgACConfig(**SMALL, arc=ARCConfig(eta_cap=1.0, cutoff_step=10**6))
    agent = EgAC(9, 3, 0.05, cfg, seed=0)
    batch = _batch()
    blend = agent.ddpg.action_transform
    inputs = blend.inputs(batch, 0)
    assert inputs is not None and blend.inputs(batch, 10**6) is None  # off from the cutoff
    mu = agent.ddpg.actor(batch.obs)
    blended = blend(batch.obs, mu, *inputs)
    grad = torch.autograd.grad(blended.sum(), mu)[0]
    # With η ~ U[0, 1] the blend passes (1 − η)-ish of μ's gradient: nonzero, below 1.
    assert torch.isfinite(grad).all()
    assert 0.0 < grad.abs().mean() < 1.0


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.5, 1.0), st.integers(2, 40))
def test_potential_hrlp_adds_a_telescoping_sum(seed, gamma, length):
    g = torch.Generator().manual_seed(seed)
    traj = torch.rand(length + 1, 1, 9, generator=g, dtype=torch.float64) * 0.3
    reward = -torch.rand(length, 1, generator=g, dtype=torch.float64)
    h = HRLP(HRLPConfig(mode="potential", potential_scale=2.0), gamma)
    no = torch.zeros(1, dtype=torch.bool)
    shaped = torch.stack([h(traj[t], traj[t + 1], reward[t], no) for t in range(length)])
    disc = gamma ** torch.arange(length, dtype=torch.float64).unsqueeze(-1)
    added = (disc * (shaped - reward)).sum()
    expect = gamma**length * h.potential(traj[-1]) - h.potential(traj[0])
    torch.testing.assert_close(added, expect.squeeze())


def _return(h: HRLP, positions: list[float]) -> float:
    """Undiscounted shaped return of a 1-D walk at distances `positions` from the target."""
    obs = torch.zeros(len(positions), 9)
    arm_position(obs)[:, 0] = torch.tensor(positions)  # target at the origin
    no = torch.zeros(1, dtype=torch.bool)
    total = 0.0
    for t in range(len(positions) - 1):
        r = -arm_position(obs[t + 1]).norm().unsqueeze(0)  # Eq. 35
        total += h(obs[t : t + 1], obs[t + 1 : t + 2], r, no).item()
    return total


def test_asymmetric_hrlp_can_be_farmed_by_oscillating():
    # Sitting on the target earns 0; oscillating 4 cm off it and back loses on Eq. 35 but
    # the progress bonus outweighs the regress penalty: the shaped return prefers it.
    steps = 41
    still = [0.0] * steps
    wobble = [0.04 * (t % 2) for t in range(steps)]
    none = HRLP(HRLPConfig(mode="none"), 0.99)
    asym = HRLP(HRLPConfig(mode="asymmetric", progress_gain=2.0, regress_gain=0.5), 0.99)
    pot = HRLP(HRLPConfig(mode="potential"), 1.0)
    assert _return(none, wobble) < _return(none, still)
    assert _return(asym, wobble) > _return(asym, still)  # farmed
    assert _return(pot, wobble) < _return(pot, still)  # potential shaping is not


def test_guide_config_errors_name_the_key():
    with pytest.raises(ValueError, match="algo.arc.eta_cap"):
        EgACConfig(arc=ARCConfig(eta_cap=1.5)).validate()
    with pytest.raises(ValueError, match="algo.encourager.theta_e"):
        EgACConfig(encourager=EncouragerConfig(theta_e=[0.5])).validate()
    with pytest.raises(ValueError, match="algo.hrlp.mode"):
        EgACConfig(hrlp=HRLPConfig(mode="heavy")).validate()
