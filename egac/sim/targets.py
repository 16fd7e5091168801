"""Floating targets and the base-sway disturbance, as batched closed-form functions of time.

Every target is a per-env parameter set drawn at episode reset plus a function
``position(params, t) -> (n, 3)`` of the episode time ``t`` ``(n,)``, so the env needs no
per-target state beyond the parameters and a reset is a masked parameter swap.

- ``drift`` (training): a start drawn in the target region (spherical ranges in the
  config), then one slow sinusoid in each of radius, azimuth and elevation with random
  frequency and phase, clamped to the region; peak speed about ``speed`` per coordinate.
- ``static``: a centre drawn in the same region, not moving.
- ``spiral`` (Exp. 1, Fig. 12): a horizontal circle of radius ``path_radius`` about
  ``center`` travelled at ``speed``, rising and falling smoothly by ``pitch`` per turn
  over three turns.
- ``planar_arc`` (Exp. 2, Fig. 16): a horizontal arc of ``arc_angle`` about ``center``,
  swept back and forth with peak path speed ``speed``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from egac.sim.config import DisturbanceConfig, TargetConfig

SPIRAL_TURNS = 3.0


def _scale(u: Tensor, lo: float, hi: float) -> Tensor:
    return lo + (hi - lo) * u


def _spherical(cfg: TargetConfig, u: Tensor) -> Tensor:
    """(radius, azimuth, elevation) uniform in radius, azimuth and sin elevation, ``(n, 3)``."""
    r = _scale(u[:, 0], *cfg.radius_range)
    az = _scale(u[:, 1], *(math.radians(a) for a in cfg.azimuth_range))
    sin_el = _scale(u[:, 2], *(math.sin(math.radians(e)) for e in cfg.elevation_range))
    return torch.stack((r, az, torch.asin(sin_el)), -1)


def sample_region(cfg: TargetConfig, u: Tensor) -> Tensor:
    """Points uniform in (radius, azimuth, sin elevation) of the target region, ``(n, 3)``,
    from uniforms ``u`` ``(n, 3)`` in [0, 1)."""
    r, az, el = _spherical(cfg, u).unbind(-1)
    return torch.stack((r * torch.cos(el) * torch.cos(az), r * torch.cos(el) * torch.sin(az),
                        r * torch.sin(el)), -1)


class Target:
    """Batched target of one ``kind``; ``params`` is a ``(n, k)`` tensor owned by the env."""

    def __init__(self, cfg: TargetConfig):
        self.cfg = cfg
        self.kind = cfg.kind
        self.center = cfg.center

    @property
    def num_params(self) -> int:
        return 9 if self.kind == "drift" else 3

    @property
    def num_uniforms(self) -> int:
        """Uniforms one reset consumes."""
        return {"drift": 9, "static": 3}.get(self.kind, 0)

    def sample(self, u: Tensor) -> Tensor:
        """Per-env parameters at reset, ``(n, num_params)``, from uniforms ``(n, num_uniforms)``."""
        if self.kind == "static":
            return sample_region(self.cfg, u[:, :3])
        if self.kind == "drift":
            # (radius, azimuth, elevation) of the start, then ω and phase per coordinate.
            r, az, el = _spherical(self.cfg, u[:, :3]).unbind(-1)
            omega = _scale(u[:, 3:6], 0.3, 1.0)
            phase = _scale(u[:, 6:9], 0.0, 2 * math.pi)
            return torch.cat((torch.stack((r, az, el), -1), omega, phase), -1)
        # Experiment trajectories are deterministic: the parameters are the centre.
        c = torch.tensor(self.center, device=u.device, dtype=u.dtype)
        return c.expand(u.shape[0], 3)

    def position(self, params: Tensor, t: Tensor) -> Tensor:
        """Target position in the world frame at episode time ``t`` ``(n,)``, ``(n, 3)``."""
        cfg = self.cfg
        c = params[:, :3]
        if self.kind == "static":
            return c
        if self.kind == "drift":
            # Drift in spherical coordinates (radius, azimuth, elevation), each a sinusoid
            # of peak speed `speed` clamped to the region, so targets stay reachable.
            omega, phase = params[:, 3:6], params[:, 6:9]
            r0, az0, el0 = params[:, 0], params[:, 1], params[:, 2]
            wave = (cfg.speed / omega) * (torch.sin(omega * t[:, None] + phase) - torch.sin(phase))
            r = (r0 + wave[:, 0]).clamp(*cfg.radius_range)
            az = (az0 + wave[:, 1] / r0).clamp(*(math.radians(a) for a in cfg.azimuth_range))
            el = (el0 + wave[:, 2] / r0).clamp(*(math.radians(e) for e in cfg.elevation_range))
            return torch.stack(
                (r * torch.cos(el) * torch.cos(az), r * torch.cos(el) * torch.sin(az),
                 r * torch.sin(el)), -1
            )
        radius = max(cfg.path_radius, 1e-9)
        if self.kind == "spiral":
            return c + spiral_offset(cfg, (cfg.speed / radius) * t)
        # planar_arc: φ(t) = (arc/2) sin(ωt), peak path speed R·(arc/2)·ω = speed.
        half = 0.5 * math.radians(cfg.arc_angle)
        omega = cfg.speed / max(radius * half, 1e-9)
        return c + arc_offset(cfg, half * torch.sin(omega * t))


def spiral_offset(cfg: TargetConfig, theta: Tensor) -> Tensor:
    """The spiral about its centre at path angle ``theta`` ``(n,)``, ``(n, 3)``: the circle
    of radius ``path_radius``, rising and falling by ``pitch`` per turn over three turns."""
    radius = max(cfg.path_radius, 1e-9)
    height = cfg.pitch * SPIRAL_TURNS
    dz = -0.5 * height * torch.cos(theta / SPIRAL_TURNS)
    return torch.stack((radius * torch.cos(theta), radius * torch.sin(theta), dz), -1)


def arc_offset(cfg: TargetConfig, phi: Tensor) -> Tensor:
    """The planar arc about its centre at arc angle ``phi`` ``(n,)``, ``(n, 3)``."""
    radius = max(cfg.path_radius, 1e-9)
    return torch.stack(
        (radius * (torch.cos(phi) - 1.0), radius * torch.sin(phi), torch.zeros_like(phi)), -1
    )


def path_distance_range(cfg: TargetConfig, samples: int = 8192) -> tuple[float, float]:
    """Nearest and farthest distance [m] from the shoulder of a ``spiral`` or
    ``planar_arc`` path, over the whole path whatever its speed (the path is periodic).

    Sampled along the path angle: with the default 8192 samples the spiral's points are
    under 0.2 mm apart, so the extent is exact to that.
    """
    c = torch.tensor(cfg.center, dtype=torch.float64)
    if cfg.kind == "spiral":
        theta = torch.linspace(0.0, 2 * math.pi * SPIRAL_TURNS, samples, dtype=torch.float64)
        p = c + spiral_offset(cfg, theta)
    else:
        half = 0.5 * math.radians(cfg.arc_angle)
        p = c + arc_offset(cfg, torch.linspace(-half, half, samples, dtype=torch.float64))
    d = p.norm(dim=-1)
    return float(d.min()), float(d.max())


class BaseSway:
    """Wind-driven sway d(t) of the drone body, a sum of sinusoids with per-env phases.

    The arm's base moves by d(t) in the world, so the target seen in the body frame moves by
    −d(t), and every link feels the inertial acceleration −d̈(t) (added to gravity).
    """

    def __init__(self, cfg: DisturbanceConfig):
        self.enabled = cfg.kind == "base_sway"
        self.amplitude = list(cfg.amplitude)
        self.omega = [2 * math.pi * f for f in cfg.frequency]

    @property
    def num_params(self) -> int:
        """Phases per env (zero when the sway is off)."""
        return 3 * len(self.omega) if self.enabled else 0

    def sample(self, u: Tensor) -> Tensor:
        """Per-env phases ``(n, num_params)`` from uniforms of the same shape."""
        return _scale(u, 0.0, 2 * math.pi)

    def displacement_and_accel(
        self, phases: Tensor, t: Tensor, amp: Tensor
    ) -> tuple[Tensor, Tensor]:
        """d(t) and d̈(t) ``(n, 3)`` for phases ``(n, 3k)``, time ``t`` ``(n,)`` and the
        per-axis amplitudes ``amp`` ``(3,)``."""
        d = dd = None
        for k, w in enumerate(self.omega):
            s = torch.sin(w * t[:, None] + phases[:, 3 * k : 3 * k + 3]) * amp
            d = s if d is None else d + s
            dd = -(w * w) * s if dd is None else dd - (w * w) * s
        return d, dd
