"""Lagrangian dynamics (Eq. 31, README "Dynamics"), checked against autograd and energy."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from egac.numerics import flush_denormal_scope
from egac.sim import dynamics as dyn
from egac.sim import kinematics as kin
from egac.sim.config import DynamicsConfig, ServoConfig

P = dyn.ArmParams.from_config(DynamicsConfig(), ServoConfig())


def _random_state(n: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    q = (torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    qd = torch.randn(n, 3, generator=g, dtype=torch.float64) * 2.0
    return q, qd


def _lagrangian_kinetic(q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
    """T from the point-mass positions of the D-H geometry, independent of `terms`."""
    _, j2 = kin.point_jacobian(q, P.r2, 0.0)
    _, j3 = kin.point_jacobian(q, P.l2, P.r3)
    v2 = j2 @ qd
    v3 = j3 @ qd
    return 0.5 * (P.i1 * qd[0] ** 2 + P.m2 * v2 @ v2 + P.m3 * v3 @ v3)


def test_mass_matrix_is_symmetric_positive_definite():
    q, _ = _random_state(2000)
    d = dyn.mass_matrix(q, P)
    torch.testing.assert_close(d, d.transpose(-1, -2))
    assert (torch.linalg.eigvalsh(d) > 0).all()


def test_mass_matrix_and_coriolis_match_autograd_of_the_lagrangian():
    q, qd = _random_state(20, seed=1)
    g_vec = torch.tensor([0.0, 0.0, -P.gravity], dtype=torch.float64)
    for qi, qdi in zip(q, qd, strict=True):
        _check_against_autograd(qi, qdi, g_vec)


def _check_against_autograd(qi, qdi, g_vec):
    d_ref = torch.autograd.functional.hessian(lambda v: _lagrangian_kinetic(qi, v), qdi)

    # B = Ḋ q̇ − ∂T/∂q, with Ḋ q̇ = ∂/∂q (∂T/∂q̇) · q̇.
    def dt_dqd(qq):
        return torch.autograd.functional.jacobian(
            lambda v: _lagrangian_kinetic(qq, v), qdi, create_graph=True)

    ddot_qd = torch.autograd.functional.jacobian(dt_dqd, qi) @ qdi
    dt_dq = torch.autograd.functional.jacobian(lambda qq: _lagrangian_kinetic(qq, qdi), qi)
    g_ref = torch.autograd.functional.jacobian(lambda qq: dyn.potential_energy(qq, P), qi)
    *_, b, g = dyn.terms(qi, qdi, g_vec, P)
    torch.testing.assert_close(dyn.mass_matrix(qi, P), d_ref)
    torch.testing.assert_close(b, ddot_qd - dt_dq)
    torch.testing.assert_close(g, g_ref)


def test_gravity_term_follows_apparent_gravity_direction():
    # A base accelerating up by a = g doubles the apparent gravity (inertial force).
    q, _ = _random_state(50, seed=2)
    g0 = torch.tensor([0.0, 0.0, -P.gravity], dtype=torch.float64).expand(50, 3)
    _, _, _, _, _, ga = dyn.terms(q, torch.zeros_like(q), g0, P)
    _, _, _, _, _, gb = dyn.terms(q, torch.zeros_like(q), 2 * g0, P)
    torch.testing.assert_close(gb, 2 * ga)
    # A sideways acceleration gives a torque on joint 1 where the arm sticks out.
    side = torch.tensor([0.0, 3.0, 0.0], dtype=torch.float64).expand(50, 3)
    _, _, _, _, _, gs = dyn.terms(q, torch.zeros_like(q), side, P)
    assert gs[:, 0].abs().max() > 0.01


def _energy(q, qd):
    return dyn.kinetic_energy(q, qd, P) + dyn.potential_energy(q, P)


def _swing_start(n: int = 64):
    """Random swings about the hanging rest pose (θ2 = 90°: link 2 straight down)."""
    g = torch.Generator().manual_seed(0)
    u = torch.rand(n, 2, generator=g, dtype=torch.float64) - 0.5
    q = torch.stack((torch.zeros(n, dtype=torch.float64), math.pi / 2 + u[:, 0], u[:, 1]), -1)
    qd = 0.5 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    return q, qd


def _swing_energy_error(h: float, integrator: str, seconds: float = 5.0) -> float:
    q, qd = _swing_start()
    e0 = _energy(q, qd)
    q1, qd1 = dyn.physics_substeps(q, qd, q, None, P, h, round(seconds / h), integrator,
                                   servo=False)
    return ((_energy(q1, qd1) - e0).abs() / (e0.abs() + 0.1)).max().item()


def test_passive_arm_conserves_energy():
    # A 5 s chaotic double-pendulum swing with τ = 0. RK4's energy error must shrink at its
    # order (16x per halving of h), which only a model derived from one Lagrangian does:
    # the paper's printed D(q) (no cos q3 coupling) drifts whatever the step.
    coarse = _swing_energy_error(5e-3, "rk4")
    fine = _swing_energy_error(2.5e-3, "rk4")
    assert fine < 1e-6
    assert coarse / fine > 10.0


def test_semi_implicit_euler_energy_error_stays_bounded():
    # The fast default integrator is first order and, with a configuration-dependent mass
    # matrix, not symplectic: over the same 5 s swing at the env's default 5 ms sub-step we
    # measured a 1.4 % energy error; it must stay within a few percent, not grow.
    assert _swing_energy_error(5e-3, "semi_implicit_euler") < 0.03


def test_servo_brings_joints_to_target_within_torque_limits():
    q = torch.tensor([[0.0, -1.2, 1.8]] * 3, dtype=torch.float64)
    target = torch.tensor([[0.5, -0.8, 1.2], [-0.3, -1.5, 2.2], [0.0, -1.2, 1.8]],
                          dtype=torch.float64)
    q1, qd1 = dyn.physics_substeps(q, torch.zeros_like(q), target, None, P, 5e-3, 400)
    torch.testing.assert_close(q1, target, atol=1e-3, rtol=0)
    assert qd1.abs().max() < 1e-2


def test_servo_holds_still_against_gravity():
    q = torch.tensor([[0.2, -0.3, 0.9]], dtype=torch.float64)
    q1, _ = dyn.physics_substeps(q, torch.zeros_like(q), q, None, P, 5e-3, 200)
    torch.testing.assert_close(q1, q, atol=1e-9, rtol=0)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 300), seed=st.integers(0, 2**31 - 1),
       rk4=st.booleans(), sway=st.booleans(), servo=st.booleans(),
       dtype=st.sampled_from([torch.float32, torch.float64]), scale=st.sampled_from([1.0, 40.0]))
def test_the_numpy_physics_is_the_tensor_physics_bit_for_bit(n, seed, rk4, sway, servo, dtype,
                                                              scale):
    # The eager CPU path (dyn.NUMPY_MAX_ENVS) against the tensor loop it stands in for, on
    # states far outside what an episode reaches too (torque limits and angle wraps hit).
    g = torch.Generator().manual_seed(seed)
    q, qd, qt = (scale * torch.randn(3, n, generator=g, dtype=dtype).T for _ in range(3))
    g_vec = (torch.tensor([0.0, 0.0, -P.gravity], dtype=dtype)
             + 3 * torch.randn(n, 3, generator=g, dtype=dtype)) if sway else None
    args = (q, qd, qt, g_vec, P, 0.002, 5, "rk4" if rk4 else "semi_implicit_euler", servo)
    assert dyn._on_numpy(q, qd, qt, g_vec)
    on_numpy = dyn.physics_substeps(*args)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dyn, "NUMPY_MAX_ENVS", 0)
        assert not dyn._on_numpy(q, qd, qt, g_vec)
        on_tensors = dyn.physics_substeps(*args)
    for a, b in zip(on_numpy, on_tensors, strict=True):
        assert a.shape == b.shape == (n, 3) and a.dtype == b.dtype == dtype
        assert a.stride() == b.stride() == (1, n)  # (3, n) storage, as the next call wants
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)


def test_the_physics_takes_the_tensor_loop_where_numpy_cannot_stand_in():
    q = torch.zeros(4, 3)
    assert dyn._on_numpy(q, q, q, None)
    assert not dyn._on_numpy(q.requires_grad_(), q, q, None)
    assert not dyn._on_numpy(torch.zeros(4, 3), torch.zeros(4, 3, dtype=torch.float64),
                             torch.zeros(4, 3), None)
    assert not dyn._on_numpy(torch.zeros(4, 3, dtype=torch.bfloat16),
                             torch.zeros(4, 3, dtype=torch.bfloat16),
                             torch.zeros(4, 3, dtype=torch.bfloat16), None)
    big = torch.zeros(dyn.NUMPY_MAX_ENVS + 1, 3)
    assert not dyn._on_numpy(big, big, big, None)
    one = torch.zeros(3)  # outside the documented (n, 3)
    assert not dyn._on_numpy(one, one, one, None)
    # Under a torch.func transform or forward-mode AD the tensors carry what numpy drops.
    seen = []
    torch.func.vmap(lambda x: seen.append(dyn._on_numpy(x, x, x, None)) or x)(
        torch.zeros(2, 4, 3))
    with torch.autograd.forward_ad.dual_level():
        dual = torch.autograd.forward_ad.make_dual(torch.zeros(4, 3), torch.ones(4, 3))
        plain = torch.zeros(4, 3)
        seen.append(dyn._on_numpy(dual, plain, plain, None))
        tangent = torch.autograd.forward_ad.unpack_dual(
            dyn.physics_substeps(dual, torch.zeros(4, 3), torch.ones(4, 3), None, P, 0.002,
                                 2)[0]).tangent
    assert seen == [False, False] and tangent is not None


@pytest.mark.parametrize("flush", [False, True])
@pytest.mark.parametrize("scale", [1e-38, 1e-40])
def test_the_numpy_physics_flushes_subnormals_as_the_tensor_loop_does(flush, scale):
    # Training runs with flush_denormal on (egac/numerics.py): the CPU's FTZ/DAZ flags apply
    # to numpy's arithmetic as to torch's, so the two paths stay equal on subnormal states.
    g = torch.Generator().manual_seed(0)
    q, qd, qt = (scale * torch.randn(3, 50, generator=g).T for _ in range(3))
    with flush_denormal_scope(flush):  # the mode the calling thread had is restored
        on_numpy = dyn.physics_substeps(q, qd, qt, None, P, 0.002, 5)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(dyn, "NUMPY_MAX_ENVS", 0)
            on_tensors = dyn.physics_substeps(q, qd, qt, None, P, 0.002, 5)
    subnormal = [((x != 0) & (x.abs() < torch.finfo(x.dtype).tiny)).any() for x in on_numpy]
    assert any(subnormal) != flush  # the inputs reach subnormals unless flushed
    for a, b in zip(on_numpy, on_tensors, strict=True):
        assert torch.equal(a, b)
