"""Kinematics of the airborne robotic arm (paper Section 3.1.1, Eq. 13-19, Table 2).

All functions are batched over any leading shape and differentiable. Joint vectors are
``(..., 5)`` (θ1..θ5, radians), positions ``(..., 3)`` (metres, body frame, Z0 up).
With setting 9 (θ4 = −(θ2+θ3), θ5 = 0) the end-effector position depends only on
θ1..θ3, so the dynamic model and the Jacobian use ``q = (θ1, θ2, θ3)``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

L2 = 0.2  # m, setting 8
L3 = 0.15  # m, setting 8
R_MIN = abs(L2 - L3)
R_MAX = L2 + L3
# Commands are projected this far inside the reachable shell so that IK stays off the
# fully stretched / fully folded singularities, where dθ/dp is unbounded.
SHELL_MARGIN = 1e-3
# Below this horizontal distance from the joint-1 axis, atan2(py, px) is meaningless.
AXIS_EPS = 1e-6


def dh_transforms(theta: Tensor, l2: float = L2, l3: float = L3) -> list[Tensor]:
    """The five link transforms of Eq. 13 (D-H table 2), each ``(..., 4, 4)``."""
    c = torch.cos(theta)
    s = torch.sin(theta)
    zero = torch.zeros_like(theta[..., 0])
    one = torch.ones_like(zero)

    def mat(rows: list[list[Tensor]]) -> Tensor:
        return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)

    c1, c2, c3, c4, c5 = c.unbind(-1)
    s1, s2, s3, s4, s5 = s.unbind(-1)
    t01 = mat([[c1, -s1, zero, zero], [s1, c1, zero, zero], [zero, zero, one, zero],
               [zero, zero, zero, one]])
    t12 = mat([[c2, -s2, zero, zero], [zero, zero, one, zero], [-s2, -c2, zero, zero],
               [zero, zero, zero, one]])
    t23 = mat([[c3, -s3, zero, l2 * one], [s3, c3, zero, zero], [zero, zero, one, zero],
               [zero, zero, zero, one]])
    t34 = mat([[c4, -s4, zero, l3 * one], [s4, c4, zero, zero], [zero, zero, one, zero],
               [zero, zero, zero, one]])
    t45 = mat([[c5, -s5, zero, zero], [zero, zero, -one, zero], [s5, c5, zero, zero],
               [zero, zero, zero, one]])
    return [t01, t12, t23, t34, t45]


def fk_dh(theta: Tensor, l2: float = L2, l3: float = L3) -> Tensor:
    """⁰₅T as the product of Eq. 14, ``(..., 4, 4)``. Reference for :func:`fk`."""
    out = None
    for t in dh_transforms(theta, l2, l3):
        out = t if out is None else out @ t
    return out


def fk(
    theta: Tensor, l2: float = L2, l3: float = L3, *, rotation: bool = False
) -> Tensor | tuple[Tensor, Tensor]:
    """Closed-form forward kinematics, Eq. 16.

    Args:
        theta: joint angles ``(..., 5)``.
        rotation: also return the rotation part r11..r33 of Eq. 16, ``(..., 3, 3)``.

    Returns:
        the end-effector position ``(..., 3)`` (and the rotation when asked).
    """
    t1, t2, t3, t4, t5 = theta.unbind(-1)
    c1, s1 = torch.cos(t1), torch.sin(t1)
    rho = l2 * torch.cos(t2) + l3 * torch.cos(t2 + t3)
    p = torch.stack((c1 * rho, s1 * rho, -l2 * torch.sin(t2) - l3 * torch.sin(t2 + t3)), -1)
    if not rotation:
        return p
    t234 = t2 + t3 + t4
    c234, s234 = torch.cos(t234), torch.sin(t234)
    c5, s5 = torch.cos(t5), torch.sin(t5)
    r = torch.stack(
        (
            torch.stack((c1 * c234 * c5 - s1 * s5, -c1 * c234 * s5 - s1 * c5, c1 * s234), -1),
            torch.stack((s1 * c234 * c5 + c1 * s5, -s1 * c234 * s5 + c1 * c5, s1 * s234), -1),
            torch.stack((-s234 * c5, s234 * s5, c234), -1),
        ),
        -2,
    )
    return p, r


def full_joints(q: Tensor) -> Tensor:
    """Extend ``(..., 3)`` joints θ1..θ3 to the 5-vector with setting 9 (θ4 = −(θ2+θ3), θ5 = 0)."""
    t4 = -(q[..., 1] + q[..., 2])
    return torch.cat((q, t4.unsqueeze(-1), torch.zeros_like(t4).unsqueeze(-1)), -1)


def _project_components(px, py, pz, l2, l3, margin):
    """Per-component :func:`project_to_shell` (no reductions over a last dim, so a compiled
    step keeps one vectorised loop)."""
    r_lo = abs(l2 - l3) + margin
    r_hi = l2 + l3 - margin
    r2 = px * px + py * py + pz * pz
    # sqrt of a clamped square: finite gradients at the origin too.
    r = r2.clamp_min(1e-18).sqrt()
    reachable = (r >= r_lo) & (r <= r_hi)
    scale = r.clamp(r_lo, r_hi) / r
    # The origin has no radial direction: send it straight down to the inner shell, on the
    # joint-1 axis, where IK keeps θ1 (so no azimuth needs inventing).
    at_origin = r2 <= 1e-18
    px = torch.where(at_origin, 0.0, px * scale)
    py = torch.where(at_origin, 0.0, py * scale)
    pz = torch.where(at_origin, -r_lo, pz * scale)
    return px, py, pz, reachable


def project_to_shell(
    p: Tensor,
    l2: float = L2,
    l3: float = L3,
    margin: float = SHELL_MARGIN,
) -> tuple[Tensor, Tensor]:
    """Project positions radially into the reachable shell ``|l2−l3| + m ≤ |p| ≤ l2+l3 − m``.

    Returns ``(p_projected, reachable)`` where ``reachable`` (``(...,)`` bool) is True where
    ``p`` already lay inside the shell. The origin (no radial direction) is sent straight
    down to the inner shell.
    """
    px, py, pz, reachable = _project_components(*p.unbind(-1), l2, l3, margin)
    return torch.stack((px, py, pz), -1), reachable


def ik(
    p: Tensor,
    l2: float = L2,
    l3: float = L3,
    theta1_fallback: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Inverse kinematics on the elbow branch θ3 ∈ (0, π), Eq. 17-19 with setting 9.

    Args:
        p: target end-effector positions ``(..., 3)``.
        theta1_fallback: θ1 to keep where ``px = py = 0`` (atan2 undefined), ``(...,)``;
            zero when not given.

    Returns:
        ``(theta, reachable)``: joint angles ``(..., 5)`` that reach the projection of ``p``
        into the reachable shell (never NaN), and the reachability mask ``(...,)``.
    """
    theta1, theta2, theta3, reachable = ik_components(*p.unbind(-1), l2, l3, theta1_fallback)
    theta4 = -(theta2 + theta3)
    theta = torch.stack((theta1, theta2, theta3, theta4, torch.zeros_like(theta1)), -1)
    return theta, reachable


def ik_components(
    px: Tensor, py: Tensor, pz: Tensor, l2: float = L2, l3: float = L3,
    theta1_fallback: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`ik` on separate coordinate tensors, returning ``(θ1, θ2, θ3, reachable)``.

    The simulator's step calls this form: with no stacked intermediates, a compiled step
    reads and writes every coordinate contiguously and stays one vectorised loop.
    """
    px, py, pz, reachable = _project_components(px, py, pz, l2, l3, SHELL_MARGIN)
    rho2 = px * px + py * py
    on_axis = rho2 < AXIS_EPS * AXIS_EPS
    rho = rho2.clamp_min(1e-18).sqrt()
    fallback = torch.zeros_like(px) if theta1_fallback is None else theta1_fallback
    # atan2 is fed a harmless point on the axis so that its gradient stays finite there too.
    theta1 = torch.where(  # Eq. 17
        on_axis, fallback, torch.atan2(torch.where(on_axis, 0.0, py), torch.where(on_axis, 1.0, px))
    )
    c3 = (rho2 + pz * pz - l2 * l2 - l3 * l3) / (2.0 * l2 * l3)  # Eq. 19
    c3 = c3.clamp(-1.0, 1.0)
    s3 = torch.sqrt((1.0 - c3 * c3).clamp_min(0.0))  # positive root: elbow branch
    theta3 = torch.atan2(s3, c3)
    theta2 = -torch.atan2(pz, rho) - torch.atan2(l3 * s3, l2 + l3 * c3)
    return theta1, theta2, theta3, reachable & ~on_axis


def ee_position_components(q1: Tensor, q2: Tensor, q3: Tensor, l2: float = L2,
                           l3: float = L3) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`ee_position` on separate joint tensors: ``(px, py, pz)``."""
    rho = l2 * torch.cos(q2) + l3 * torch.cos(q2 + q3)
    z = -l2 * torch.sin(q2) - l3 * torch.sin(q2 + q3)
    return rho * torch.cos(q1), rho * torch.sin(q1), z


def point_jacobian(q: Tensor, a: float, r: float) -> tuple[Tensor, Tensor]:
    """Position and Jacobian of the point at distance ``r`` along link 3 when link 2 is ``a`` long.

    The point is ``x = (ρ c1, ρ s1, z)`` with ``ρ = a c2 + r c23``, ``z = −a s2 − r s23``; with
    ``a = l2, r = l3`` it is the end effector (Eq. 16), with ``a = r2, r = 0`` the centroid of
    link 2. Returns ``x`` ``(..., 3)`` and ``∂x/∂q`` ``(..., 3, 3)`` for ``q = (θ1, θ2, θ3)``.
    """
    q1, q2, q3 = q.unbind(-1)
    c1, s1 = torch.cos(q1), torch.sin(q1)
    c2, s2 = torch.cos(q2), torch.sin(q2)
    c23, s23 = torch.cos(q2 + q3), torch.sin(q2 + q3)
    rho = a * c2 + r * c23
    z = -a * s2 - r * s23
    drho2 = -a * s2 - r * s23
    dz2 = -a * c2 - r * c23
    drho3 = -r * s23
    dz3 = -r * c23
    x = torch.stack((rho * c1, rho * s1, z), -1)
    zero = torch.zeros_like(q1)
    jac = torch.stack(
        (
            torch.stack((-rho * s1, drho2 * c1, drho3 * c1), -1),
            torch.stack((rho * c1, drho2 * s1, drho3 * s1), -1),
            torch.stack((zero, dz2, dz3), -1),
        ),
        -2,
    )
    return x, jac


def ee_position(q: Tensor, l2: float = L2, l3: float = L3) -> Tensor:
    """End-effector position ``(..., 3)`` from ``q = (θ1, θ2, θ3)`` (Eq. 16 under setting 9)."""
    return torch.stack(ee_position_components(*q.unbind(-1), l2, l3), -1)


def ee_state(q: Tensor, qd: Tensor, l2: float = L2, l3: float = L3) -> tuple[Tensor, Tensor]:
    """End-effector position and velocity ṗ = J q̇, each ``(n, 3)`` (views of (3, n) storage).

    Written out per coordinate (no batched matmul, no stacked intermediates) because the
    simulator calls it in its compiled step.
    """
    q1, q2, q3 = q.unbind(-1)
    w1, w2, w3 = qd.unbind(-1)
    c1, s1 = torch.cos(q1), torch.sin(q1)
    c2, s2 = torch.cos(q2), torch.sin(q2)
    c23, s23 = torch.cos(q2 + q3), torch.sin(q2 + q3)
    rho = l2 * c2 + l3 * c23
    z = -l2 * s2 - l3 * s23
    w23 = w2 + w3
    rho_dot = -l2 * s2 * w2 - l3 * s23 * w23
    z_dot = -l2 * c2 * w2 - l3 * c23 * w23
    p = torch.stack((rho * c1, rho * s1, z), 0).T
    v = torch.stack((rho_dot * c1 - rho * s1 * w1, rho_dot * s1 + rho * c1 * w1, z_dot), 0).T
    return p, v


def jacobian(q: Tensor, l2: float = L2, l3: float = L3) -> Tensor:
    """End-effector Jacobian ``∂p/∂q`` ``(..., 3, 3)`` for ``q = (θ1, θ2, θ3)``; ṗ = J q̇."""
    return point_jacobian(q, l2, l3)[1]


def workspace_radii(l2: float = L2, l3: float = L3) -> tuple[float, float]:
    """Inner and outer radius of the reachable shell."""
    return abs(l2 - l3), l2 + l3


DEG = math.pi / 180.0
