"""Configuration dataclasses of the simulator.

These are the schema under the Hydra groups ``env``, ``target`` and ``disturbance``
(registered in :mod:`egac.config`); they are plain dataclasses, so the simulator can be
built without Hydra too. Every field carries a one-line docstring; ``validate()`` raises a
:class:`egac.checks.ConfigError` (a ``ValueError``) naming the key for an out-of-range value.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from egac.checks import ConfigError, check, check_finite
from egac.sim.kinematics import L2, L3, R_MAX, R_MIN


def check_pair(pair: list[float], key: str, lo: float, hi: float, unit: str = "") -> None:
    """``[a, b]`` with ``lo <= a <= b <= hi``: the two-number ranges of the target region."""
    check(len(pair) == 2, key, f"must be [lo, hi], got {list(pair)}")
    check(pair[0] <= pair[1], key, "must be [lo, hi] with lo <= hi")
    check(lo <= pair[0] and pair[1] <= hi, key, f"must lie within [{lo}, {hi}]{unit}, got "
          f"{list(pair)}")


@dataclass
class DynamicsConfig:
    """Lagrangian 3-joint arm (README "Dynamics"); the paper gives no inertial values."""

    m2: float = 0.35
    """Mass of link 2 with the joint-3 drive [kg], a point mass at r2."""
    r2: float = 0.10
    """Distance of link 2's centroid from joint 2 [m] (link length l2 = 0.2)."""
    m3: float = 0.25
    """Mass of link 3 with the wrist (joints 4-5) and tool [kg], a point mass at r3."""
    r3: float = 0.10
    """Distance of link 3's centroid from joint 3 [m] (link length l3 = 0.15)."""
    i1: float = 2.0e-3
    """Inertia of the joint-1 turntable about Z0 [kg m²]."""
    gravity: float = 9.81
    """Gravity along −Z0 [m/s²]."""
    damping: float = 0.0
    """Viscous joint friction [N m s/rad] (0: passive arm conserves energy)."""

    def validate(self, prefix: str = "env.dynamics") -> None:
        check_finite(self, prefix)
        for k in ("m2", "m3", "r2", "r3", "i1"):
            check(getattr(self, k) > 0, f"{prefix}.{k}", f"must be > 0, got {getattr(self, k)}")
        check(self.gravity >= 0, f"{prefix}.gravity", f"must be >= 0, got {self.gravity}")
        check(self.damping >= 0, f"{prefix}.damping", f"must be >= 0, got {self.damping}")
        # A centroid off its own link is not the arm the kinematics describe.
        for k, length in (("r2", L2), ("r3", L3)):
            check(getattr(self, k) <= length, f"{prefix}.{k}",
                  f"must be <= the link length {length} m, got {getattr(self, k)}")


@dataclass
class ServoConfig:
    """Computed-torque PD joint servo toward the IK joint targets (Fig. 6 'ARA power system')."""

    omega: float = 30.0
    """Closed-loop natural frequency of each joint [rad/s]: Kp = ω², Kd = 2ζω."""
    zeta: float = 1.0
    """Closed-loop damping ratio (1 = critically damped)."""
    torque_limit: list[float] = field(default_factory=lambda: [2.0, 4.0, 2.0])
    """Torque limits of joints 1-3 [N m]; joint 2 needs about 1.1 N m to hold the arm out."""

    def validate(self, prefix: str = "env.servo") -> None:
        check_finite(self, prefix)
        check(self.omega > 0, f"{prefix}.omega", f"must be > 0, got {self.omega}")
        check(self.zeta > 0, f"{prefix}.zeta", f"must be > 0, got {self.zeta}")
        check(
            len(self.torque_limit) == 3 and all(t > 0 for t in self.torque_limit),
            f"{prefix}.torque_limit",
            f"must be 3 positive numbers, got {list(self.torque_limit)}",
        )


@dataclass
class TargetConfig:
    """Floating target (Hydra group ``target``).

    ``drift`` (training), ``spiral`` (Exp. 1), ``planar_arc`` (Exp. 2), ``static``.
    """

    kind: str = "drift"
    """One of drift, spiral, planar_arc, static."""
    speed: float = 0.03
    """drift: typical target speed [m/s]; spiral / planar_arc: speed along the path [m/s]."""
    radius_range: list[float] = field(default_factory=lambda: [0.12, 0.30])
    """drift / static: distance range of targets from the shoulder [m] (shell 0.05-0.35)."""
    azimuth_range: list[float] = field(default_factory=lambda: [-90.0, 90.0])
    """drift / static: θ1 range of targets [deg]; the front half keeps off the drone body."""
    elevation_range: list[float] = field(default_factory=lambda: [-60.0, 45.0])
    """drift / static: elevation range of targets above the X0-Y0 plane [deg]."""
    center: list[float] = field(default_factory=lambda: [0.20, 0.0, 0.0])
    """spiral / planar_arc: centre of the path [m]."""
    path_radius: float = 0.06
    """spiral / planar_arc: radius of the circle or arc [m]."""
    pitch: float = 0.04
    """spiral: rise per turn along Z0 [m]."""
    arc_angle: float = 180.0
    """planar_arc: swept angle of the arc [deg], travelled back and forth."""

    def validate(self, prefix: str = "target") -> None:
        check_finite(self, prefix)
        kinds = ("drift", "spiral", "planar_arc", "static")
        check(self.kind in kinds, f"{prefix}.kind", f"must be one of {kinds}, got {self.kind!r}")
        check(self.speed >= 0, f"{prefix}.speed", f"must be >= 0, got {self.speed}")
        check(len(self.radius_range) == 2, f"{prefix}.radius_range",
              f"must be [lo, hi], got {list(self.radius_range)}")
        lo, hi = self.radius_range
        check(0.05 < lo <= hi < 0.35, f"{prefix}.radius_range",
              f"must satisfy 0.05 < lo <= hi < 0.35 (reachable shell), got {[lo, hi]}")
        check_pair(self.azimuth_range, f"{prefix}.azimuth_range", -180.0, 180.0, " deg")
        check(len(self.elevation_range) == 2, f"{prefix}.elevation_range",
              f"must be [lo, hi], got {list(self.elevation_range)}")
        check(-90 <= self.elevation_range[0] <= self.elevation_range[1] <= 90,
              f"{prefix}.elevation_range", "must be [lo, hi] within [-90, 90]")
        check(len(self.center) == 3, f"{prefix}.center", "must have 3 entries")
        check(self.path_radius >= 0, f"{prefix}.path_radius", "must be >= 0")
        check(0 <= self.arc_angle <= 360, f"{prefix}.arc_angle",
              f"must be in [0, 360] deg, got {self.arc_angle}")
        if self.kind in ("spiral", "planar_arc"):
            self._check_path_reachable(prefix)

    def check_reach(self, sway: float, prefix: str = "target") -> None:
        """With the drone body swaying by up to ``sway`` metres (the base moves, so the
        target seen from the shoulder moves by as much), every target must still lie in
        the shell the arm reaches: R_MIN + sway < |p| < R_MAX − sway. :meth:`validate` checks
        the still base; :func:`egac.config.validate` calls this with
        :meth:`DisturbanceConfig.max_displacement`."""
        if sway <= 0:
            return
        why = (f" with the base swaying up to {sway:.3f} m (disturbance=base_sway, "
               "disturbance.amplitude)")
        if self.kind in ("spiral", "planar_arc"):
            self._check_path_reachable(prefix, sway, why)
            return
        lo, hi = self.radius_range
        check(R_MIN + sway < lo and hi < R_MAX - sway, f"{prefix}.radius_range",
              f"must satisfy {R_MIN + sway:.3f} < lo <= hi < {R_MAX - sway:.3f}{why}, "
              f"got {[lo, hi]}")

    def _check_path_reachable(self, prefix: str, margin: float = 0.0, why: str = "") -> None:
        """The whole spiral or arc must lie in the shell the arm reaches, R_MIN < |p| < R_MAX
        from the shoulder, ``margin`` inside it (drift and static targets are kept there by
        ``radius_range``)."""
        # Imported here: egac.sim.targets builds on this module.
        from egac.sim.targets import path_distance_range

        def inside(extent: tuple[float, float]) -> bool:
            return R_MIN + margin < extent[0] and extent[1] < R_MAX - margin

        near, far = path_distance_range(self)
        if inside((near, far)):
            return
        # Name the key that moved the path out: the centre itself, else the spiral's rise,
        # else the radius of the circle or arc.
        centre = math.sqrt(sum(c * c for c in self.center))
        if not inside((centre, centre)):
            key = "center"
        elif self.kind == "spiral" and inside(
                path_distance_range(dataclasses.replace(self, pitch=0.0))):
            key = "pitch"
        else:
            key = "path_radius"
        shape = (f"pitch {self.pitch}" if self.kind == "spiral"
                 else f"arc_angle {self.arc_angle}")
        raise ConfigError(
            f"{prefix}.{key}: the {self.kind} path (center {list(self.center)}, path_radius "
            f"{self.path_radius}, {shape}) lies {near:.3f}-{far:.3f} m from the shoulder; "
            f"the arm reaches only {R_MIN + margin:.3g}-{R_MAX - margin:.3g} m{why}")


@dataclass
class DisturbanceConfig:
    """Base disturbance (Hydra group ``disturbance``): ``none`` or ``base_sway``."""

    kind: str = "none"
    """none, or base_sway: the drone body shakes under wind."""
    amplitude: list[float] = field(default_factory=lambda: [0.01, 0.01, 0.005])
    """base_sway: sway amplitude along X0, Y0, Z0 [m] of each of the two sinusoids."""
    frequency: list[float] = field(default_factory=lambda: [0.7, 1.9])
    """base_sway: the two sway frequencies [Hz]; phases are random per env."""

    def max_displacement(self) -> float:
        """The farthest the base can sway [m]: every sinusoid at its peak at once,
        ``len(frequency)`` × ‖amplitude‖ (0 without sway)."""
        if self.kind != "base_sway":
            return 0.0
        return len(self.frequency) * math.sqrt(sum(a * a for a in self.amplitude))

    def validate(self, prefix: str = "disturbance") -> None:
        check_finite(self, prefix)
        check(self.kind in ("none", "base_sway"), f"{prefix}.kind",
              f"must be 'none' or 'base_sway', got {self.kind!r}")
        check(len(self.amplitude) == 3 and all(a >= 0 for a in self.amplitude),
              f"{prefix}.amplitude", "must be 3 numbers >= 0")
        check(all(a <= R_MAX for a in self.amplitude), f"{prefix}.amplitude",
              f"must be <= {R_MAX} m (the arm's reach) each, got {list(self.amplitude)}")
        check(len(self.frequency) >= 1 and all(f > 0 for f in self.frequency),
              f"{prefix}.frequency", "must be one or more numbers > 0")


ENV_KINDS = ("ara", "gym")
"""``env.kind``: the ARA simulator (``env=default``) or a gymnasium env (``env=gym``)."""


@dataclass
class EnvConfig:
    """The ARA tracking MDP (Eq. 2, 35, settings 1-3; DESIGN.md §3), or with ``kind: gym``
    a gymnasium env by its id (egac/gym_vector.py).

    A gymnasium env takes ``kind``, ``id`` and ``num_envs`` from here and its own time limit,
    spaces and rewards from its registration; every other key (and the ``target`` and
    ``disturbance`` groups) is the ARA's and is ignored for it.
    """

    kind: str = "ara"
    """ara (the airborne robotic arm) or gym (any gymnasium env with a Box action space)."""
    id: str = "Pendulum-v1"
    """kind=gym: the gymnasium id, e.g. Pendulum-v1 (the public yardstick's task)."""
    num_envs: int = 1
    """Environments stepped together in one batch (the paper uses 1); for kind=gym, copies
    of ``id`` in a gymnasium ``SyncVectorEnv``."""
    action_mode: str = "delta_position"
    """delta_position: p_cmd = p_a + a (default, README "Action"); acceleration: Eq. 2 literally."""
    action_bound: float = 0.05
    """|a_i| bound, setting 6; larger actions are clipped to it."""
    control_dt: float = 0.05
    """Control period [s] (one env step)."""
    substeps: int = 10
    """Physics sub-steps per control step."""
    integrator: str = "semi_implicit_euler"
    """semi_implicit_euler (fast, default) or rk4 (accurate, for checks)."""
    success_threshold: float = 0.05
    """Episode ends successfully when ‖p_t − p_a‖ <= this [m] (setting 2)."""
    max_episode_steps: int = 256
    """Γ, setting 2: episodes are truncated after this many steps."""
    terminate_on_success: bool = True
    """End the episode on success (training); evaluation rollouts set it False to track."""
    compile: bool = False
    """torch.compile the whole step (one fused kernel; a one-off compile of tens of seconds)."""
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    servo: ServoConfig = field(default_factory=ServoConfig)

    def validate(self, prefix: str = "env") -> None:
        check_finite(self, prefix)
        check(self.kind in ENV_KINDS, f"{prefix}.kind",
              f"must be one of {ENV_KINDS}, got {self.kind!r}")
        check(self.num_envs >= 1, f"{prefix}.num_envs", f"must be >= 1, got {self.num_envs}")
        if self.kind == "gym":
            check_gym_id(self.id, f"{prefix}.id")
        modes = ("delta_position", "acceleration")
        check(self.action_mode in modes, f"{prefix}.action_mode",
              f"must be one of {modes}, got {self.action_mode!r}")
        check(self.action_bound > 0, f"{prefix}.action_bound", "must be > 0")
        check(self.control_dt > 0, f"{prefix}.control_dt", "must be > 0")
        check(self.substeps >= 1, f"{prefix}.substeps", "must be >= 1")
        integrators = ("semi_implicit_euler", "rk4")
        check(self.integrator in integrators, f"{prefix}.integrator",
              f"must be one of {integrators}, got {self.integrator!r}")
        check(self.success_threshold > 0, f"{prefix}.success_threshold", "must be > 0")
        check(self.max_episode_steps >= 1, f"{prefix}.max_episode_steps", "must be >= 1")
        check(self.success_threshold < 2 * R_MAX, f"{prefix}.success_threshold",
              f"must be < {2 * R_MAX} m (the workspace's diameter; every step would "
              f"succeed), got {self.success_threshold}")
        self.dynamics.validate(f"{prefix}.dynamics")
        self.servo.validate(f"{prefix}.servo")
        rho = servo_step_radius(self.servo.omega, self.servo.zeta, self.control_dt / self.substeps,
                                self.integrator)
        if rho >= 1.0:
            fix = next((n for n in range(self.substeps + 1, 10_001) if servo_step_radius(
                self.servo.omega, self.servo.zeta, self.control_dt / n, self.integrator) < 1.0),
                None)
            raise ConfigError(
                f"{prefix}.substeps: the servo's integration diverges with "
                f"{prefix}.servo.omega={self.servo.omega:g}, zeta={self.servo.zeta:g} at "
                f"h = control_dt / substeps = {self.control_dt / self.substeps:.4g} s "
                f"({self.integrator}: growth factor {rho:.3g} per sub-step >= 1); "
                + (f"use {prefix}.substeps >= {fix}" if fix else
                   f"lower {prefix}.servo.omega or {prefix}.control_dt"))


def check_gym_id(env_id: str, key: str = "env.id") -> None:
    """Raise :class:`ConfigError` naming ``key`` unless gymnasium has ``env_id`` registered
    (its spaces are checked where the env is built: egac/gym_vector.py)."""
    import importlib

    import gymnasium as gym  # the ARA's configs need no gymnasium

    module, _, name = env_id.rpartition(":")  # gymnasium's "module:Env-v0" imports module
    try:
        if module:
            importlib.import_module(module)
        gym.spec(name)
    except (gym.error.Error, ImportError) as e:
        first = next((line for line in str(e).splitlines() if line.strip()), type(e).__name__)
        raise ConfigError(f"{key}: no gymnasium env {env_id!r} is registered ({first})"
                          ) from None


def servo_step_radius(omega: float, zeta: float, h: float, integrator: str) -> float:
    """Spectral radius of one integration sub-step of the linear servo loop
    q̈ = −ω² q − 2ζω q̇ (Kp = ω², Kd = 2ζω, without torque limits or the arm's coupling).

    Below 1 is necessary for the simulation to stay finite: at or above it the joint state
    grows every sub-step. Semi-implicit Euler updates q̇ first, then q with the new q̇;
    RK4 is the classical fourth-order step of the same linear system.
    """
    a, b = -omega * omega, -2.0 * zeta * omega  # the system matrix [[0, 1], [a, b]]
    if integrator == "rk4":
        # I + hA + (hA)²/2 + (hA)³/6 + (hA)⁴/24, as a 2 × 2 matrix product chain.
        m = [[1.0, 0.0], [0.0, 1.0]]
        term = [[1.0, 0.0], [0.0, 1.0]]
        for k in range(1, 5):
            # term ← term · hA / k, with A = [[0, 1], [a, b]]
            term = [[t1 * a * h / k, (t0 + t1 * b) * h / k] for t0, t1 in term]
            m = [[m[i][j] + term[i][j] for j in range(2)] for i in range(2)]
    else:
        m = [[1.0 + h * h * a, h * (1.0 + h * b)], [h * a, 1.0 + h * b]]
    tr, det = m[0][0] + m[1][1], m[0][0] * m[1][1] - m[0][1] * m[1][0]
    disc = tr * tr / 4.0 - det
    if disc >= 0:
        root = math.sqrt(disc)
        return max(abs(tr / 2.0 + root), abs(tr / 2.0 - root))
    return math.sqrt(det)  # complex pair: |λ|² = det
