"""Kinematics (Eq. 13-19, Table 2)."""

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from egac.sim import kinematics as kin


def test_fk_equals_product_of_dh_matrices():
    g = torch.Generator().manual_seed(0)
    theta = (torch.rand(2000, 5, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    p, r = kin.fk(theta, rotation=True)
    t = kin.fk_dh(theta)
    torch.testing.assert_close(p, t[:, :3, 3], atol=1e-12, rtol=0)
    torch.testing.assert_close(r, t[:, :3, :3], atol=1e-12, rtol=0)


def test_paper_sanity_pose():
    theta = torch.tensor([0.0, -90.0, 90.0, 90.0, 0.0], dtype=torch.float64) * kin.DEG
    torch.testing.assert_close(kin.fk(theta), torch.tensor([0.15, 0.0, 0.2], dtype=torch.float64))


@settings(max_examples=300, deadline=None)
@given(
    t1=st.floats(-3.1, 3.1),
    t2=st.floats(-3.1, 3.1),
    t3=st.floats(0.2, math.pi - 0.4),
)
def test_ik_inverts_fk_on_elbow_branch(t1, t2, t3):
    q = torch.tensor([t1, t2, t3], dtype=torch.float64)
    p = kin.fk(kin.full_joints(q))
    rho = math.hypot(p[0].item(), p[1].item())
    theta, reachable = kin.ik(p)
    assert reachable.item() == (rho >= kin.AXIS_EPS)
    # IK returns the elbow-branch solution that reaches p (θ1 may differ by π when the arm
    # reaches back over the axis: both poses put the tool at p).
    torch.testing.assert_close(kin.fk(theta), p, atol=1e-9, rtol=0)
    assert 0.0 <= theta[2].item() <= math.pi
    assert theta[3].item() == -(theta[1].item() + theta[2].item())
    assert theta[4].item() == 0.0


def test_ik_recovers_joints_in_front_reach():
    g = torch.Generator().manual_seed(1)
    n = 5000
    q = torch.stack(
        (
            (torch.rand(n, generator=g) * 2 - 1) * 3.0,
            (torch.rand(n, generator=g) * 2 - 1) * 1.2,
            torch.rand(n, generator=g) * 2.4 + 0.3,
        ),
        -1,
    ).double()
    p = kin.fk(kin.full_joints(q))
    keep = (kin.L2 * torch.cos(q[:, 1]) + kin.L3 * torch.cos(q[:, 1] + q[:, 2])) > 1e-3
    theta, _ = kin.ik(p[keep])
    torch.testing.assert_close(theta[:, :3], q[keep], atol=1e-7, rtol=0)


def test_unreachable_and_axis_positions_are_finite_and_masked():
    p = torch.tensor(
        [
            [1.0, 0.5, -0.3],  # far outside
            [0.01, 0.0, 0.0],  # inside the inner hole
            [0.0, 0.0, 0.0],  # origin
            [0.0, 0.0, 0.2],  # on the joint-1 axis
            [0.0, 0.0, -5.0],  # on the axis and outside
            [0.15, 0.05, 0.1],  # fine
        ]
    )
    fallback = torch.full((6,), 0.7)
    theta, reachable = kin.ik(p, theta1_fallback=fallback)
    assert torch.isfinite(theta).all()
    assert reachable.tolist() == [False, False, False, False, False, True]
    # On the axis, θ1 keeps the fallback.
    assert theta[3, 0].item() == fallback[3].item()
    r = kin.fk(theta).norm(dim=-1)
    lo, hi = kin.workspace_radii()
    assert (r >= lo).all() and (r <= hi).all()
    # Projection is radial: a far point is reached along its own direction.
    d = kin.fk(theta[0:1])[0]
    torch.testing.assert_close(d / d.norm(), p[0] / p[0].norm(), atol=1e-5, rtol=0)


def test_ik_gradient_is_finite_everywhere():
    p = torch.tensor([[0.0, 0.0, 0.2], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.2, 0.1, 0.0]],
                     requires_grad=True)
    theta, _ = kin.ik(p)
    kin.fk(theta).sum().backward()
    assert torch.isfinite(p.grad).all()


def test_jacobian_matches_autograd():
    q = torch.tensor([[0.3, -0.7, 1.1], [-2.0, 0.4, 2.5]], dtype=torch.float64)
    jac = kin.jacobian(q)
    for i in range(q.shape[0]):
        ref = torch.autograd.functional.jacobian(lambda x: kin.fk(kin.full_joints(x)), q[i])
        torch.testing.assert_close(jac[i], ref)


def test_ee_state_is_fk_and_jacobian_times_joint_velocity():
    g = torch.Generator().manual_seed(3)
    q = torch.randn(50, 3, generator=g, dtype=torch.float64)
    qd = torch.randn(50, 3, generator=g, dtype=torch.float64)
    p, v = kin.ee_state(q, qd)
    torch.testing.assert_close(p, kin.fk(kin.full_joints(q)))
    torch.testing.assert_close(v, (kin.jacobian(q) @ qd.unsqueeze(-1)).squeeze(-1))
