"""Lagrangian dynamics of the 3 driven joints, τ = D(q)q̈ + B(q, q̇) + G(q) (Eq. 31).

The paper's printed D(q), B and G (Eq. 32-34) do not come from one geometry (link 2 uses
cos²q2 where link 3 uses sin q2, and D22/D23 miss the cos q3 coupling), so they do not
conserve energy. We derive the model from the same D-H geometry as the kinematics
(README "Dynamics"): link 2 and link 3 are point masses m2, m3 at r2, r3 along the links,
joint 1 carries a turntable inertia I1, and the wrist (θ4 = −(θ2+θ3), θ5 = 0) is slaved.

A point at distance r along link 3 lies at ρ = l2 c2 + r c23 from the Z0 axis and at
height z = −l2 s2 − r s23, so with T = ½ Σ m (ρ̇² + ρ²q̇1² + ż²):

    D11 = I1 + m2 r2² c2² + m3 (l2 c2 + r3 c23)²
    D22 = m2 r2² + m3 (l2² + r3² + 2 l2 r3 c3),   D23 = m3 (r3² + l2 r3 c3),   D33 = m3 r3²
    D12 = D13 = 0

B follows from the Christoffel symbols of D and G = −Σ m Jᵀ g_vec, where g_vec is the
apparent gravity in the body frame (gravity minus the base acceleration, so base sway
enters as an inertial force).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch._C._functorch import maybe_current_level
from torch.autograd import forward_ad

from egac.sim.config import DynamicsConfig, ServoConfig
from egac.sim.kinematics import L2, L3


@dataclass(frozen=True)
class ArmParams:
    """Plain-float parameters of the arm and servo, read once outside the hot loop."""

    m2: float
    r2: float
    m3: float
    r3: float
    i1: float
    l2: float
    l3: float
    gravity: float
    damping: float
    kp: float
    kd: float
    torque_limit: tuple[float, float, float]

    @classmethod
    def from_config(cls, dyn: DynamicsConfig, servo: ServoConfig) -> ArmParams:
        return cls(
            m2=dyn.m2, r2=dyn.r2, m3=dyn.m3, r3=dyn.r3, i1=dyn.i1, l2=L2, l3=L3,
            gravity=dyn.gravity, damping=dyn.damping,
            kp=servo.omega**2, kd=2.0 * servo.zeta * servo.omega,
            torque_limit=tuple(float(t) for t in servo.torque_limit),
        )


def _trig(q: Tensor) -> tuple[Tensor, ...]:
    q1, q2, q3 = q.unbind(-1)
    c1, s1 = torch.cos(q1), torch.sin(q1)
    c2, s2 = torch.cos(q2), torch.sin(q2)
    c3, s3 = torch.cos(q3), torch.sin(q3)
    c23 = c2 * c3 - s2 * s3
    s23 = s2 * c3 + c2 * s3
    return c1, s1, c2, s2, c3, s3, c23, s23


def _terms(q: Tensor, qd: Tensor, p: ArmParams):
    """Entries of D, the vector B, and the geometry that G needs (see :func:`terms`)."""
    c1, s1, c2, s2, c3, s3, c23, s23 = _trig(q)
    qd1, qd2, qd3 = qd.unbind(-1)
    m2, r2, m3, r3, l2 = p.m2, p.r2, p.m3, p.r3, p.l2
    rho2 = r2 * c2
    rho3 = l2 * c2 + r3 * c23
    d11 = p.i1 + m2 * rho2 * rho2 + m3 * rho3 * rho3
    d22 = m2 * r2 * r2 + m3 * (l2 * l2 + r3 * r3 + 2.0 * l2 * r3 * c3)
    d23 = m3 * (r3 * r3 + l2 * r3 * c3)
    d33 = m3 * r3 * r3
    # Christoffel symbols: ∂D11/∂q2, ∂D11/∂q3 and h = −∂D23/∂q3 = m3 l2 r3 s3.
    dz3_2 = l2 * s2 + r3 * s23  # −∂ρ3/∂q2
    dd11_2 = -2.0 * (m2 * rho2 * r2 * s2 + m3 * rho3 * dz3_2)
    dd11_3 = -2.0 * m3 * rho3 * r3 * s23
    h = m3 * l2 * r3 * s3
    b1 = dd11_2 * qd1 * qd2 + dd11_3 * qd1 * qd3
    b2 = -0.5 * dd11_2 * qd1 * qd1 - h * (2.0 * qd2 * qd3 + qd3 * qd3)
    b3 = -0.5 * dd11_3 * qd1 * qd1 + h * qd2 * qd2
    b = torch.stack((b1, b2, b3), -1)
    # ∂U/∂q for a unit apparent gravity along the radial (h), tangential (t), vertical (z)
    # directions; G = −Σ m Jᵀ g_vec is linear in g_vec.
    geo = (c1, s1, -(m2 * rho2 + m3 * rho3), m2 * r2 * s2 + m3 * dz3_2,
           m2 * r2 * c2 + m3 * rho3, m3 * r3 * s23, m3 * r3 * c23)
    return d11, d22, d23, d33, b, geo


def _gravity(geo, g_vec: Tensor) -> Tensor:
    c1, s1, g1t, g2h, g2z, g3h, g3z = geo
    gx, gy, gz = g_vec.unbind(-1)
    gh = c1 * gx + s1 * gy
    gt = c1 * gy - s1 * gx
    return torch.stack((g1t * gt, g2h * gh + g2z * gz, g3h * gh + g3z * gz), -1)


def terms(q: Tensor, qd: Tensor, g_vec: Tensor, p: ArmParams) -> tuple[Tensor, ...]:
    """The non-zero entries of D, and B, G of Eq. 31 for ``q, q̇`` ``(..., 3)``.

    Args:
        g_vec: apparent gravity in the body frame ``(..., 3)`` [m/s²].

    Returns:
        ``(d11, d22, d23, d33, b, g)``; ``d33`` is a float, ``b, g`` are ``(..., 3)``.
    """
    d11, d22, d23, d33, b, geo = _terms(q, qd, p)
    return d11, d22, d23, d33, b, _gravity(geo, g_vec)


def mass_matrix(q: Tensor, p: ArmParams) -> Tensor:
    """D(q) ``(..., 3, 3)``, for checks; the hot path uses the entries of :func:`terms`."""
    d11, d22, d23, d33, _, _ = _terms(q, torch.zeros_like(q), p)
    z = torch.zeros_like(d11)
    d33 = torch.full_like(d11, d33)
    return torch.stack(
        (torch.stack((d11, z, z), -1), torch.stack((z, d22, d23), -1),
         torch.stack((z, d23, d33), -1)),
        -2,
    )


def kinetic_energy(q: Tensor, qd: Tensor, p: ArmParams) -> Tensor:
    """T = ½ q̇ᵀ D(q) q̇, ``(...,)``."""
    return 0.5 * torch.einsum("...i,...ij,...j->...", qd, mass_matrix(q, p), qd)


def potential_energy(q: Tensor, p: ArmParams) -> Tensor:
    """U = Σ m g z of the two point masses (gravity along −Z0), ``(...,)``."""
    s2 = torch.sin(q[..., 1])
    s23 = torch.sin(q[..., 1] + q[..., 2])
    z2 = -p.r2 * s2
    z3 = -p.l2 * s2 - p.r3 * s23
    return p.gravity * (p.m2 * z2 + p.m3 * z3)


def wrap_angle(x: Tensor) -> Tensor:
    """Wrap to [−π, π)."""
    return torch.remainder(x + torch.pi, 2.0 * torch.pi) - torch.pi


class TorchOps:
    """The three operations of :func:`servo_rhs` that are not arithmetic, on tensors."""

    pi = torch.pi

    @staticmethod
    def cos_sin(*xs: Tensor) -> tuple[list[Tensor], list[Tensor]]:
        return [torch.cos(x) for x in xs], [torch.sin(x) for x in xs]

    @staticmethod
    def remainder(a: Tensor, b: float) -> Tensor:
        return torch.remainder(a, b)

    @staticmethod
    def clamp(x: Tensor, lo: float, hi: float) -> Tensor:
        return x.clamp(lo, hi)


TORCH_OPS = TorchOps()


class NumpyOps:
    """:class:`TorchOps` on numpy arrays (the eager CPU path of :func:`physics_substeps`).

    cos and sin are torch's own kernels on the same arrays (zero-copy views), one call per
    array as :class:`TorchOps` makes them, so they round as the tensor path does; the
    remainder is torch's float kernel written out (fmod, exact, moved into b's sign).
    """

    pi = torch.pi

    @staticmethod
    def cos_sin(*xs: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        ts = [torch.from_numpy(x) for x in xs]
        return [torch.cos(t).numpy() for t in ts], [torch.sin(t).numpy() for t in ts]

    @staticmethod
    def remainder(a: np.ndarray, b: float) -> np.ndarray:
        mod = np.fmod(a, b)
        return np.where((mod != 0) & ((b < 0) != (mod < 0)), mod + b, mod)

    @staticmethod
    def clamp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
        # torch's clamp kernel, min(max(x, lo), hi), NaN kept (np.clip's wrapper is slower).
        return np.minimum(np.maximum(x, lo), hi)


NUMPY_OPS = NumpyOps()

NUMPY_MAX_ENVS = 4096
"""Up to this many envs an eager CPU :func:`physics_substeps` runs its arithmetic on numpy
arrays: the same float32 operations in the same order (``+ − × ÷`` are correctly rounded
in both, a Python float operand is cast to the array's type first in both: torch's wrapped
scalars, numpy 2's weak scalars, NEP 50), so the same bits (a NaN's payload and sign
aside, which numpy's fmod and torch's remainder set differently), without the dispatch cost of
~800 small torch calls per env step: about half the time per step up to 64 envs
(``benchmarks/ab_eager.py``; RESULTS.md "Eager paths without the dispatch overhead").
Past it torch's (multi-threaded) kernels run it."""


def servo_rhs(p: ArmParams, qt: tuple, g: tuple | None, ops: Any,
              limits: tuple, servo: bool = True) -> Callable[..., tuple]:
    """``f(q1, q2, q3, q̇1, q̇2, q̇3) -> (q̈1, q̈2, q̈3)``: Eq. 31's forward dynamics under the
    computed-torque PD servo, for joint targets ``qt`` and apparent gravity ``g`` (3-tuples;
    None for plain gravity).

    Written once for two number types: (n,) tensors (:func:`physics_substeps`, ``ops`` =
    :data:`TORCH_OPS`) and float32 scalars (:mod:`egac.sim.scalar`, whose ``ops`` mirror
    torch's rounding). Besides arithmetic it calls only ``ops.cos_sin``, ``ops.remainder``,
    ``ops.clamp`` and ``ops.pi``; ``limits`` are the torque limits ``((lo, hi),)*3`` in the
    caller's number type. Python-float constants enter both types rounded to float32 first
    (torch's wrapped scalars, numpy's weak scalars), which keeps the two bit for bit equal.
    """
    m2, r2, m3, r3, l2, i1 = p.m2, p.r2, p.m3, p.r3, p.l2, p.i1
    kp, kd, damping, grav = p.kp, p.kd, p.damping, p.gravity
    (lo1, hi1), (lo2, hi2), (lo3, hi3) = limits
    d22_0 = m2 * r2 * r2 + m3 * (l2 * l2 + r3 * r3)
    d22_1 = 2.0 * m3 * l2 * r3
    d23_0 = m3 * r3 * r3
    d23_1 = m3 * l2 * r3
    d33 = m3 * r3 * r3
    pi = ops.pi
    two_pi = pi + pi
    qt1, qt2, qt3 = qt
    gx, gy, gz = (None, None, None) if g is None else g

    def f(q1, q2, q3, w1, w2, w3):
        if g is None:
            (c2, c3), (s2, s3) = ops.cos_sin(q2, q3)
        else:
            (c2, c3, c1), (s2, s3, s1) = ops.cos_sin(q2, q3, q1)
        c23 = c2 * c3 - s2 * s3
        s23 = s2 * c3 + c2 * s3
        rho2 = r2 * c2
        rho3 = l2 * c2 + r3 * c23
        d11 = i1 + m2 * rho2 * rho2 + m3 * rho3 * rho3
        d22 = d22_0 + d22_1 * c3
        d23 = d23_0 + d23_1 * c3
        dz3_2 = l2 * s2 + r3 * s23
        dd11_2 = -2.0 * (m2 * rho2 * r2 * s2 + m3 * rho3 * dz3_2)
        dd11_3 = -2.0 * m3 * rho3 * r3 * s23
        hh = d23_1 * s3
        b1 = w1 * (dd11_2 * w2 + dd11_3 * w3)
        b2 = -0.5 * dd11_2 * w1 * w1 - hh * w3 * (2.0 * w2 + w3)
        b3 = -0.5 * dd11_3 * w1 * w1 + hh * w2 * w2
        g2z = m2 * rho2 + m3 * rho3
        g3z = m3 * r3 * c23
        gn2 = -grav * g2z
        gn3 = -grav * g3z
        if g is None:
            g1, g2, g3 = 0.0, gn2, gn3
        else:
            gh = c1 * gx + s1 * gy
            gt = c1 * gy - s1 * gx
            g1 = -(m2 * rho2 + m3 * rho3) * gt
            g2 = (m2 * r2 * s2 + m3 * dz3_2) * gh + g2z * gz
            g3 = m3 * r3 * s23 * gh + g3z * gz
        if servo:
            # Joint 1's error is wrapped so the turntable takes the short way round.
            e1 = ops.remainder(qt1 - q1 + pi, two_pi) - pi
            u1 = kp * e1 - kd * w1
            u2 = kp * (qt2 - q2) - kd * w2
            u3 = kp * (qt3 - q3) - kd * w3
            t1 = ops.clamp(d11 * u1 + b1, lo1, hi1)
            t2 = ops.clamp(d22 * u2 + d23 * u3 + b2 + gn2, lo2, hi2)
            t3 = ops.clamp(d23 * u2 + d33 * u3 + b3 + gn3, lo3, hi3)
            r1, rr2, rr3 = t1 - b1 - g1, t2 - b2 - g2, t3 - b3 - g3
        else:
            r1, rr2, rr3 = -b1 - g1, -b2 - g2, -b3 - g3
        if damping:
            r1, rr2, rr3 = r1 - damping * w1, rr2 - damping * w2, rr3 - damping * w3
        inv_det = 1.0 / (d22 * d33 - d23 * d23)
        return r1 / d11, (d33 * rr2 - d23 * rr3) * inv_det, (d22 * rr3 - d23 * rr2) * inv_det

    return f


def integrate(f: Callable[..., tuple], q: tuple, qd: tuple, h: float, substeps: int,
              rk4: bool) -> tuple[tuple, tuple]:
    """``substeps`` steps of length ``h`` of q̈ = f(q, q̇) (3-tuples of either number type
    of :func:`servo_rhs`): classic RK4, or semi-implicit (symplectic) Euler — velocity
    first, then position."""
    q1, q2, q3 = q
    w1, w2, w3 = qd
    for _ in range(substeps):
        if rk4:
            x = (q1, q2, q3, w1, w2, w3)
            k1 = (w1, w2, w3, *f(*x))
            x2 = tuple(a + 0.5 * h * k for a, k in zip(x, k1, strict=True))
            k2 = (x2[3], x2[4], x2[5], *f(*x2))
            x3 = tuple(a + 0.5 * h * k for a, k in zip(x, k2, strict=True))
            k3 = (x3[3], x3[4], x3[5], *f(*x3))
            x4 = tuple(a + h * k for a, k in zip(x, k3, strict=True))
            k4 = (x4[3], x4[4], x4[5], *f(*x4))
            q1, q2, q3, w1, w2, w3 = (
                a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
            )
        else:
            a1, a2, a3 = f(q1, q2, q3, w1, w2, w3)
            w1, w2, w3 = w1 + h * a1, w2 + h * a2, w3 + h * a3
            q1, q2, q3 = q1 + h * w1, q2 + h * w2, q3 + h * w3
    return (q1, q2, q3), (w1, w2, w3)


def physics_substeps(
    q: Tensor, qd: Tensor, q_target: Tensor, g_vec: Tensor | None, p: ArmParams, h: float,
    substeps: int, integrator: str = "semi_implicit_euler", servo: bool = True,
) -> tuple[Tensor, Tensor]:
    """Advance the servoed arm by ``substeps`` physics steps of length ``h``.

    Each sub-step applies the computed-torque PD servo τ = D(Kp e − Kd q̇) + B + G_nominal,
    clipped to the torque limits (the servo knows gravity but not the base acceleration, so
    sway acts as an unmodelled disturbance), then the forward dynamics
    q̈ = D⁻¹(τ − B − G − damping·q̇) of Eq. 31 with the apparent gravity ``g_vec``.

    Shapes: ``q, q̇, q_target`` ``(n, 3)``, ``g_vec`` ``(n, 3)`` or None for plain gravity.
    ``servo=False`` gives the passive arm (τ = 0). A pure function of tensors (no host
    syncs, no data-dependent branches), so ``torch.compile`` can fuse it.

    The loop runs on one contiguous ``(n,)`` tensor per joint (structure of arrays): the
    same equations as :func:`terms`, without stacking, so eager mode does few large ops
    and the compiler can vectorise one fused loop. Eager on the CPU with up to
    :data:`NUMPY_MAX_ENVS` envs the same loop runs on numpy arrays (:class:`NumpyOps`),
    bit for bit what the tensors give; the result is then two numpy-backed tensors.
    """
    limits = tuple((-x, x) for x in p.torque_limit)
    rk4 = integrator == "rk4"
    if _on_numpy(q, qd, q_target, g_vec):
        rows = [np.ascontiguousarray(x.numpy().T) for x in (q, qd, q_target)]
        g_np = None if g_vec is None else tuple(np.ascontiguousarray(g_vec.numpy().T))
        f_np = servo_rhs(p, tuple(rows[2]), g_np, NUMPY_OPS, limits, servo)
        q_np, w_np = integrate(f_np, tuple(rows[0]), tuple(rows[1]), h, substeps, rk4)
        return torch.from_numpy(np.stack(q_np)).T, torch.from_numpy(np.stack(w_np)).T
    qt = tuple(x.contiguous() for x in q_target.unbind(-1))
    g = None if g_vec is None else tuple(x.contiguous() for x in g_vec.unbind(-1))
    f = servo_rhs(p, qt, g, TORCH_OPS, limits, servo)
    q1, q2, q3 = (x.contiguous() for x in q.unbind(-1))
    w1, w2, w3 = (x.contiguous() for x in qd.unbind(-1))
    (q1, q2, q3), (w1, w2, w3) = integrate(f, (q1, q2, q3), (w1, w2, w3), h, substeps, rk4)
    # Returned as (n, 3) views of (3, n) storage, so the next call's per-joint rows are
    # contiguous again (strided rows keep the compiler from vectorising the loop).
    return torch.stack((q1, q2, q3), 0).T, torch.stack((w1, w2, w3), 0).T


def in_graph_transform() -> bool:
    """Under ``torch.compile`` or inside a ``torch.func`` transform (``vmap``, ``grad``):
    where the eager shortcuts (the physics on numpy arrays here, plain autograd and direct
    parameter slots in :mod:`egac.algos.functional`) give way to torch's own path."""
    return torch.compiler.is_compiling() or maybe_current_level() is not None


def _on_numpy(*xs: Tensor | None) -> bool:
    """Whether :func:`physics_substeps` runs on numpy arrays (:data:`NUMPY_MAX_ENVS`):
    eager (not under ``torch.compile``, a ``torch.func`` transform or forward-mode AD), CPU,
    ``(n, 3)`` float32 or float64 inputs of one dtype, no autograd, few envs."""
    if in_graph_transform() or forward_ad._current_level >= 0:
        return False
    ts = [x for x in xs if x is not None]
    return (ts[0].shape[0] <= NUMPY_MAX_ENVS and len({x.dtype for x in ts}) == 1
            and ts[0].dtype in (torch.float32, torch.float64)
            and all(x.device.type == "cpu" and not x.requires_grad and x.dim() == 2
                    for x in ts))


def soa(x: Tensor) -> Tensor:
    """``x (n, k)`` copied into (k, n) storage and returned as an (n, k) view.

    ``clone`` rather than ``contiguous``: the latter keeps a view whose size-1 dimension has
    other strides, and a compiled step would then recompile on the next call.
    """
    return x.T.clone(memory_format=torch.contiguous_format).T
