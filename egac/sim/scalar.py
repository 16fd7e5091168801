"""One ARA env on float32 scalars: the batched step of :class:`~egac.sim.env.ARAEnv`, op for
op, for the single gymnasium env (issue 16 item 5).

An eager :class:`ARAEnv` step is ~1000 torch calls on one-element tensors, and each costs
the same few microseconds of dispatch at one env as at a thousand; a single-env step took
~3 ms. Here the same arithmetic runs on ``numpy.float32`` scalars (~0.1 µs an op), and
only what numpy cannot reproduce goes to torch, batched per dependency level into one call
on a small preallocated tensor.

Bit for bit the batched env with ``num_envs = 1`` on CPU, because every value is rounded
the way torch rounds it:

- ``+ − × ÷`` on float32 are correctly rounded in both; a Python float operand is cast to
  float32 first in both (torch's wrapped scalars, numpy 2's weak scalars, NEP 50), so each
  expression below is written exactly as the torch code it mirrors, evaluation order
  included. ``c / x`` for a tensor ``x`` is ``x.reciprocal() * c`` in torch and is written so.
- sin, cos, asin, sqrt and the norm come from torch's own kernels (its vectorised SLEEF
  routines are neither libm's nor correctly rounded, but are the same in every lane, so
  one call on ``[q2, q3]`` gives what two one-element calls give); atan2 too, kept under one
  vector width, where torch uses the scalar libm routine as it does for one env.

Each function names the torch function it mirrors; change them together.
``tests/test_gym_adapter.py`` pins the equality over long rollouts with resets for every
target kind, the base sway and both integrators. Not covered (the gymnasium adapter uses
the batched env there): ``action_mode = acceleration``, devices other than the CPU,
``env.compile``, float64.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from egac.sim import kinematics as kin
from egac.sim.config import DisturbanceConfig, EnvConfig, TargetConfig
from egac.sim.dynamics import ArmParams, integrate, servo_rhs
from egac.sim.env import ACT_DIM, ARAEnv, StepOutput, check_action
from egac.sim.obs import OBS_DIM
from egac.sim.rng import _M32, _MUL
from egac.sim.targets import SPIRAL_TURNS, BaseSway, Target

F = np.float32
_ZERO = F(0.0)
_M24 = 1.0 / (1 << 24)


def unsupported(env_cfg: EnvConfig, device: torch.device) -> str | None:
    """Why :class:`ScalarARAEnv` cannot stand in for ``ARAEnv(env_cfg)`` on ``device``, or
    None when it can."""
    if device.type != "cpu":
        return f"it runs on the CPU only (device {device})"
    if env_cfg.compile:
        return "env.compile asks for the compiled batched step"
    if env_cfg.action_mode != "delta_position":
        return f"it implements action_mode=delta_position only (got {env_cfg.action_mode!r})"
    return None


class _Torch:
    """torch's float32 CPU kernels on small preallocated tensors, numpy scalars in and out;
    with :meth:`remainder`, :meth:`clamp` and :attr:`pi` the ``ops`` of
    :func:`egac.sim.dynamics.servo_rhs` on scalars."""

    pi = F(math.pi)

    def __init__(self) -> None:
        self._bufs: dict[tuple[str, int], tuple[torch.Tensor, ...]] = {}

    def _buf(self, name: str, k: int, ins: int) -> tuple:
        key = (name, k)
        if key not in self._bufs:
            # float32 whatever the default dtype; ordinary tensors even when first made
            # under inference mode (later steps outside it write into them).
            with torch.inference_mode(False):
                ts = [torch.zeros(k, dtype=torch.float32) for _ in range(ins + 1)]
            self._bufs[key] = (*ts, *(t.numpy() for t in ts))
        return self._bufs[key]

    def __getstate__(self) -> dict:
        # Each buffer is a tensor and its numpy view of the same memory; a copy or pickle
        # would part them, so copies make their own.
        return {"_bufs": {}}

    def cos_sin(self, *xs: np.float32) -> tuple[list, list]:
        k = len(xs)
        x, c, s, xn, cn, sn = self._buf("cos_sin", k, 2)[:6]
        xn[:] = xs
        torch.cos(x, out=c)
        torch.sin(x, out=s)
        return list(cn), list(sn)

    def unary(self, fn, *xs: np.float32) -> list:
        k = len(xs)
        x, y, xn, yn = self._buf(fn.__name__, k, 1)
        xn[:] = xs
        fn(x, out=y)
        return list(yn)

    def atan2(self, ys: Sequence, xs: Sequence) -> list:
        # Under 2 × 16 lanes torch runs libm's scalar atan2f, as for a (1,) tensor.
        k = len(ys)
        y, x, o, yn, xn, on = self._buf("atan2", k, 2)
        yn[:] = ys
        xn[:] = xs
        torch.atan2(y, x, out=o)
        return list(on)

    @staticmethod
    def remainder(a: np.float32, b: np.float32) -> np.float32:
        return _remainder(a, b)

    @staticmethod
    def clamp(x: np.float32, lo: np.float32, hi: np.float32) -> np.float32:
        return _clamp(x, lo, hi)

    def norm3(self, x: np.float32, y: np.float32, z: np.float32) -> np.float32:
        v, o, vn, on = self._buf("norm3", 3, 1)
        vn[:] = (x, y, z)
        torch.linalg.vector_norm(v.view(1, 3), dim=-1, out=o[:1])
        return on[0]


def _clamp(x: np.float32, lo: np.float32, hi: np.float32) -> np.float32:
    return lo if x < lo else hi if x > hi else x


def _remainder(a: np.float32, b: np.float32) -> np.float32:
    """torch.remainder on float32: fmod (exact), moved into b's sign; NaN for ±inf, as
    torch gives it (math.fmod refuses infinities)."""
    if math.isinf(a):
        return F(math.nan)
    mod = F(math.fmod(a, b))
    if mod != 0 and (b < 0) != (mod < 0):
        mod = mod + b
    return mod


def _scale(u: np.float32, lo: float, hi: float) -> np.float32:
    """egac.sim.targets._scale."""
    return lo + (hi - lo) * u


class ScalarARAEnv:
    """``ARAEnv(num_envs=1)`` on numpy float32 scalars; numpy in and out.

    Args:
        env_cfg, target_cfg, disturbance_cfg: the configs (validated here); see
            :func:`unsupported` for what this env does not implement.
        seed: as for :class:`ARAEnv` (the same episode sequence bit for bit).

    :meth:`step` takes 3 floats; it returns the observation ``(9,)`` (the new episode's
    first where done), the true final observation, the reward, terminated, truncated,
    success and the tracking error, as :class:`~egac.sim.env.StepOutput` holds them.
    """

    num_envs = 1

    def __init__(
        self,
        env_cfg: EnvConfig | None = None,
        target_cfg: TargetConfig | None = None,
        disturbance_cfg: DisturbanceConfig | None = None,
        seed: int = 0,
    ):
        self.cfg = env_cfg = env_cfg or EnvConfig()
        self.target_cfg = target_cfg = target_cfg or TargetConfig()
        disturbance_cfg = disturbance_cfg or DisturbanceConfig()
        env_cfg.validate()
        target_cfg.validate()
        disturbance_cfg.validate()
        if env_cfg.num_envs != 1:
            raise ValueError(f"env.num_envs: ScalarARAEnv is one env, got {env_cfg.num_envs}")
        why = unsupported(env_cfg, torch.device("cpu"))
        if why:
            raise ValueError(f"ScalarARAEnv: {why}; use egac.sim.env.ARAEnv")
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.action_bound = float(env_cfg.action_bound)
        self.control_dt = float(env_cfg.control_dt)
        self.params = ArmParams.from_config(env_cfg.dynamics, env_cfg.servo)
        self.target = Target(target_cfg)
        self.sway = BaseSway(disturbance_cfg)
        self.check_finite = True
        """Refuse NaN/inf actions, as ARAEnv does."""
        self.seed = int(seed)
        self._h = self.control_dt / env_cfg.substeps
        self._substeps = int(env_cfg.substeps)
        self._rk4 = env_cfg.integrator == "rk4"
        self._threshold = F(env_cfg.success_threshold)
        self._max_steps = int(env_cfg.max_episode_steps)
        self._terminate = bool(env_cfg.terminate_on_success)
        self._g_nominal = (F(0.0), F(0.0), F(-self.params.gravity))
        self._sway_amp = tuple(F(a) for a in self.sway.amplitude)
        self._t = _Torch()
        self._reset_all()

    # ------------------------------------------------------------------ state
    def _reset_all(self) -> None:
        self.episode = 0
        self.q, self.target_params, self.sway_params = self._initial(0)
        self.qd = (_ZERO, _ZERO, _ZERO)
        self.t = _ZERO
        self.steps = 0
        self.ep_return = _ZERO

    def reset(self, seed: int | None = None) -> np.ndarray:
        """ARAEnv.reset: the first observation ``(9,)``."""
        if seed is not None:
            self.seed = int(seed)
        self._reset_all()
        return self.observe()

    def state_dict(self) -> dict:
        """The state in :meth:`ARAEnv.state_dict`'s layout (one env), so either env can
        continue the other's episode bit for bit."""
        def row(values, dtype=torch.float32):
            return torch.tensor([list(values)], dtype=dtype)

        return {"q": row(self.q), "qd": row(self.qd), "t": row([self.t])[0],
                "steps": row([self.steps], torch.long)[0],
                "ep_return": row([self.ep_return])[0], "target_params": row(self.target_params),
                "sway_params": row(self.sway_params),
                "episode": row([self.episode], torch.long)[0],
                "seed": self.seed, "num_envs": 1}

    def load_state_dict(self, sd: dict) -> None:
        if int(sd["num_envs"]) != 1:
            raise ValueError(f"env state was saved with env.num_envs={sd['num_envs']}, "
                             "this env has env.num_envs=1")
        current = self.state_dict()
        for k in ARAEnv._STATE:
            if tuple(sd[k].shape) != tuple(current[k].shape):
                raise ValueError(f"env state '{k}' has shape {tuple(sd[k].shape)}, expected "
                                 f"{tuple(current[k].shape)} (different target/disturbance?)")
        def row(k):
            return tuple(sd[k].to(torch.float32).reshape(-1).numpy())

        self.q, self.qd = row("q"), row("qd")
        self.target_params, self.sway_params = row("target_params"), row("sway_params")
        (self.t,), (self.ep_return,) = row("t"), row("ep_return")
        self.steps = int(sd["steps"].reshape(-1)[0])
        self.episode = int(sd["episode"].reshape(-1)[0])
        self.seed = int(sd["seed"])

    def _uniforms(self, episode: int, k: int) -> list:
        """egac.sim.rng.uniform for env 0."""
        def mix32(x: int) -> int:
            x = ((x >> 16) ^ x) * _MUL & _M32
            x = ((x >> 16) ^ x) * _MUL & _M32
            return (x >> 16) ^ x

        base = mix32((0 * 0x9E3779B1 + (self.seed & _M32)) & _M32)
        base = mix32((base ^ (episode & _M32)) * 0x2545F49 & _M32)
        return [F((mix32((base + i * 0x6C8E9CF5) & _M32) >> 8) * _M24) for i in range(k)]

    def _initial(self, episode: int):
        """ARAEnv._initial: joints, target and sway parameters of episode ``episode``."""
        k_t = self.target.num_uniforms
        u = self._uniforms(episode, 3 + k_t + self.sway.num_params)
        q0 = self._ik(*self._sample_region(u[:3]), _ZERO)[:3]
        tp = self._target_sample(u[3 : 3 + k_t])
        sp = tuple(_scale(x, 0.0, 2 * math.pi) for x in u[3 + k_t :])  # BaseSway.sample
        return q0, tp, sp

    # ------------------------------------------------------------- geometry
    def _spherical(self, u: Sequence) -> tuple:
        """egac.sim.targets._spherical."""
        cfg = self.target_cfg
        r = _scale(u[0], *cfg.radius_range)
        az = _scale(u[1], *(math.radians(a) for a in cfg.azimuth_range))
        sin_el = _scale(u[2], *(math.sin(math.radians(e)) for e in cfg.elevation_range))
        (el,) = self._t.unary(torch.asin, sin_el)
        return r, az, el

    def _region_point(self, r, az, el) -> tuple:
        (c_el, c_az), (s_el, s_az) = self._t.cos_sin(el, az)
        return r * c_el * c_az, r * c_el * s_az, r * s_el

    def _sample_region(self, u: Sequence) -> tuple:
        """egac.sim.targets.sample_region."""
        return self._region_point(*self._spherical(u))

    def _ik(self, px, py, pz, fallback) -> tuple:
        """egac.sim.kinematics.ik_components (with _project_components): θ1, θ2, θ3."""
        l2, l3 = kin.L2, kin.L3
        r_lo = abs(l2 - l3) + kin.SHELL_MARGIN
        r_hi = l2 + l3 - kin.SHELL_MARGIN
        r2 = px * px + py * py + pz * pz
        (r,) = self._t.unary(torch.sqrt, max(r2, F(1e-18)))
        scale = _clamp(r, F(r_lo), F(r_hi)) / r
        if r2 <= F(1e-18):
            px, py, pz = _ZERO, _ZERO, F(-r_lo)
        else:
            px, py, pz = px * scale, py * scale, pz * scale
        rho2 = px * px + py * py
        on_axis = rho2 < F(kin.AXIS_EPS * kin.AXIS_EPS)
        c3 = (rho2 + pz * pz - l2 * l2 - l3 * l3) / (2.0 * l2 * l3)
        c3 = _clamp(c3, F(-1.0), F(1.0))
        rho, s3 = self._t.unary(torch.sqrt, max(rho2, F(1e-18)), max(1.0 - c3 * c3, _ZERO))
        a1, a3, a2, a2b = self._t.atan2((_ZERO if on_axis else py, s3, pz, l3 * s3),
                                        (F(1.0) if on_axis else px, c3, rho, l2 + l3 * c3))
        theta1 = fallback if on_axis else a1
        return theta1, -a2 - a2b, a3

    def _ee_state(self, q, qd) -> tuple:
        """egac.sim.kinematics.ee_state: (p, ṗ) as 3-tuples."""
        l2, l3 = kin.L2, kin.L3
        q1, q2, q3 = q
        w1, w2, w3 = qd
        (c1, c2, c23), (s1, s2, s23) = self._t.cos_sin(q1, q2, q2 + q3)
        rho = l2 * c2 + l3 * c23
        z = -l2 * s2 - l3 * s23
        w23 = w2 + w3
        rho_dot = -l2 * s2 * w2 - l3 * s23 * w23
        z_dot = -l2 * c2 * w2 - l3 * c23 * w23
        p = (rho * c1, rho * s1, z)
        v = (rho_dot * c1 - rho * s1 * w1, rho_dot * s1 + rho * c1 * w1, z_dot)
        return p, v

    # -------------------------------------------------------------- targets
    def _target_sample(self, u: Sequence) -> tuple:
        """egac.sim.targets.Target.sample."""
        kind = self.target.kind
        if kind == "static":
            return self._sample_region(u[:3])
        if kind == "drift":
            r, az, el = self._spherical(u[:3])
            omega = tuple(_scale(x, 0.3, 1.0) for x in u[3:6])
            phase = tuple(_scale(x, 0.0, 2 * math.pi) for x in u[6:9])
            return (r, az, el, *omega, *phase)
        return tuple(F(c) for c in self.target.center)

    def _target_position(self, params: tuple, t: np.float32) -> tuple:
        """egac.sim.targets.Target.position."""
        cfg = self.target_cfg
        kind = self.target.kind
        c = params[:3]
        if kind == "static":
            return c
        if kind == "drift":
            omega, phase = params[3:6], params[6:9]
            r0, az0, el0 = c
            sins = self._t.unary(torch.sin, *(w * t + p for w, p in zip(omega, phase,
                                                                        strict=True)), *phase)
            # cfg.speed / omega is omega.reciprocal() * cfg.speed in torch.
            wave = [((F(1.0) / w) * cfg.speed) * (sins[i] - sins[3 + i])
                    for i, w in enumerate(omega)]
            r = _clamp(r0 + wave[0], *(F(x) for x in cfg.radius_range))
            az = _clamp(az0 + wave[1] / r0, *(F(math.radians(a)) for a in cfg.azimuth_range))
            el = _clamp(el0 + wave[2] / r0, *(F(math.radians(e)) for e in cfg.elevation_range))
            return self._region_point(r, az, el)
        radius = max(cfg.path_radius, 1e-9)
        if kind == "spiral":
            theta = (cfg.speed / radius) * t
            (c_th, c_z), (s_th, _) = self._t.cos_sin(theta, theta / SPIRAL_TURNS)
            height = cfg.pitch * SPIRAL_TURNS
            off = (radius * c_th, radius * s_th, -0.5 * height * c_z)
        else:  # planar_arc
            half = 0.5 * math.radians(cfg.arc_angle)
            omega = cfg.speed / max(radius * half, 1e-9)
            (s,) = self._t.unary(torch.sin, omega * t)
            phi = half * s
            (c_phi,), (s_phi,) = self._t.cos_sin(phi)
            off = (radius * (c_phi - 1.0), radius * s_phi, _ZERO)
        return tuple(a + b for a, b in zip(c, off, strict=True))

    def _sway(self, sparams: tuple, t: np.float32) -> tuple:
        """egac.sim.targets.BaseSway.displacement_and_accel: (d, d̈) as 3-tuples."""
        args = [w * t + sparams[3 * k + i] for k, w in enumerate(self.sway.omega)
                for i in range(3)]
        sins = self._t.unary(torch.sin, *args)
        d = dd = None
        for k, w in enumerate(self.sway.omega):
            s = [sins[3 * k + i] * self._sway_amp[i] for i in range(3)]
            d = s if d is None else [a + b for a, b in zip(d, s, strict=True)]
            dd = ([-(w * w) * x for x in s] if dd is None
                  else [a - (w * w) * x for a, x in zip(dd, s, strict=True)])
        return d, dd

    def _target_and_gravity(self, tparams, sparams, t) -> tuple:
        """ARAEnv._target_and_gravity."""
        p_t = self._target_position(tparams, t)
        if not self.sway.enabled:
            return p_t, None
        d, dd = self._sway(sparams, t)
        return (tuple(a - b for a, b in zip(p_t, d, strict=True)),
                tuple(g - x for g, x in zip(self._g_nominal, dd, strict=True)))

    def _observe(self, q, qd, tparams, sparams, t) -> tuple:
        """ARAEnv._observe, flattened to the 9 observation values."""
        p_a, v_a = self._ee_state(q, qd)
        p_t, _ = self._target_and_gravity(tparams, sparams, t)
        return (*p_a, *v_a, *p_t)

    # ---------------------------------------------------------------- physics
    def _physics(self, q, qd, qt, g_vec) -> tuple:
        """egac.sim.dynamics.physics_substeps (servo on): the same servo_rhs and integrate,
        on float32 scalars."""
        limits = tuple((F(-x), F(x)) for x in self.params.torque_limit)
        f = servo_rhs(self.params, qt, g_vec, self._t, limits)
        return integrate(f, q, qd, self._h, self._substeps, self._rk4)

    # ------------------------------------------------------------------- step
    def step(self, action: Sequence[float]) -> tuple:
        """ARAEnv.step for 3 floats (any float precision); returns ``(obs, final_obs,
        reward, terminated, truncated, success, error)``, the observations ``(9,)`` float32
        arrays, the rest numpy float32 / Python bool scalars."""
        a = np.asarray(action, dtype=np.float64).tolist()
        if len(a) != 3 or not all(type(x) is float for x in a):
            raise ValueError(f"action: expected 3 floats, got {action!r}")
        if self.check_finite and not all(math.isfinite(x) for x in a):
            raise ValueError("action: non-finite (NaN or inf) values in envs [0]; the env "
                             "state was left unchanged")
        return self.advance(*a)[:7]

    def advance(self, ax: float, ay: float, az: float) -> tuple:
        """:meth:`step` for 3 checked Python floats; besides what it returns, the return
        and length of the episode that ended (valid where terminated or truncated), as
        :class:`~egac.sim.env.StepOutput` holds them."""
        # float32(x) clamped to ±float32(bound), as ARAEnv's .to(float32).clamp; clamping
        # first keeps 1e300 from overflowing the cast, and rounding is monotone.
        b = self.action_bound
        ax, ay, az = (F(min(max(x, -b), b)) for x in (ax, ay, az))
        q, qd, t = self.q, self.qd, self.t
        tparams, sparams = self.target_params, self.sway_params
        # Overflow and NaN go on as in torch's kernels, which do not warn.
        with np.errstate(all="ignore"):
            # ARAEnv._pre
            px, py, pz = self._ee_position(q)
            q_target = self._ik(px + ax, py + ay, pz + az, q[0])
            g_vec = None
            if self.sway.enabled:
                _, g_vec = self._target_and_gravity(tparams, sparams,
                                                    t + 0.5 * self.control_dt)
            q, qd = self._physics(q, qd, q_target, g_vec)
            # ARAEnv._post
            t = t + self.control_dt
            steps = self.steps + 1
            final = self._observe(q, qd, tparams, sparams, t)
            error = self._t.norm3(final[6] - final[0], final[7] - final[1],
                                  final[8] - final[2])
            reward = -error  # Eq. 35
            success = bool(error <= self._threshold)
            terminated = success and self._terminate
            truncated = steps >= self._max_steps and not terminated
            ep_return = self.ep_return + reward
        final_obs = np.array(final, dtype=np.float32)
        obs = final_obs
        ended = (ep_return, steps)
        if terminated or truncated:  # ARAEnv._reset_indexed
            self.episode += 1
            q, tparams, sparams = self._initial(self.episode)
            qd, t, steps, ep_return = (_ZERO, _ZERO, _ZERO), _ZERO, 0, _ZERO
            obs = np.array(self._observe(q, qd, tparams, sparams, t), dtype=np.float32)
        self.q, self.qd, self.t, self.steps, self.ep_return = q, qd, t, steps, ep_return
        self.target_params, self.sway_params = tparams, sparams
        return (obs, final_obs, reward, terminated, truncated, success, error, *ended)

    def observe(self) -> np.ndarray:
        """ARAEnv.observe: the current observation ``(9,)``."""
        with np.errstate(all="ignore"):  # a non-finite state: as torch, without warnings
            return np.array(self._observe(self.q, self.qd, self.target_params,
                                          self.sway_params, self.t), dtype=np.float32)

    def _ee_position(self, q) -> tuple:
        """egac.sim.kinematics.ee_position_components."""
        l2, l3 = kin.L2, kin.L3
        q1, q2, q3 = q
        (c1, c2, c23), (s1, s2, s23) = self._t.cos_sin(q1, q2, q2 + q3)
        rho = l2 * c2 + l3 * c23
        z = -l2 * s2 - l3 * s23
        return rho * c1, rho * s1, z


class SingleARAEnv:
    """``ARAEnv(num_envs=1)`` itself — its tensors in and out, :class:`StepOutput`, state
    dict and errors — stepped by :class:`ScalarARAEnv`: the same numbers bit for bit, ~5x
    faster a step (0.55-0.76 against 3.0-3.9 ms on one core, ``benchmarks/ab_eager.py``).
    The trainer's env for one env where :func:`unsupported` finds nothing
    (:func:`egac.trainer.make_env`).

    ``q`` and ``qd`` are ``(1, 3)`` copies of the joint state (for reading; write the state
    through :meth:`load_state_dict`); the rest of ARAEnv's state is in :meth:`state_dict`.
    Its outputs are plain tensors: an action that requires grad gives outputs without a
    graph (``ARAEnv``'s would carry one through its tensor ops).
    """

    obs_dim = OBS_DIM
    act_dim = ACT_DIM
    num_envs = 1

    def __init__(
        self,
        env_cfg: EnvConfig | None = None,
        target_cfg: TargetConfig | None = None,
        disturbance_cfg: DisturbanceConfig | None = None,
        seed: int = 0,
    ):
        self.sim = ScalarARAEnv(env_cfg, target_cfg, disturbance_cfg, seed)
        self.cfg, self.target_cfg = self.sim.cfg, self.sim.target_cfg
        self.device, self.dtype = self.sim.device, self.sim.dtype
        self.action_bound, self.control_dt = self.sim.action_bound, self.sim.control_dt
        self.check_finite = True
        """Refuse NaN/inf actions, as ARAEnv does (:meth:`step` checks, not ``self.sim``)."""

    @property
    def seed(self) -> int:
        return self.sim.seed

    @property
    def q(self) -> Tensor:
        return torch.tensor([self.sim.q], dtype=torch.float32)

    @property
    def qd(self) -> Tensor:
        return torch.tensor([self.sim.qd], dtype=torch.float32)

    def reset(self, seed: int | None = None) -> Tensor:
        """ARAEnv.reset: the first observation ``(1, 9)``."""
        return torch.from_numpy(self.sim.reset(seed))[None]

    def observe(self) -> Tensor:
        """ARAEnv.observe: the current observation ``(1, 9)``."""
        return torch.from_numpy(self.sim.observe())[None]

    def step(self, action: Tensor) -> StepOutput:
        """ARAEnv.step for an action ``(1, 3)``."""
        check_action(action, 1, self.device, self.check_finite)
        obs, final_obs, reward, terminated, truncated, success, error, ret, length = (
            self.sim.advance(*action[0].tolist()))
        if obs is final_obs:  # two tensors, as ARAEnv gives them
            obs = obs.copy()
        return StepOutput(obs=torch.from_numpy(obs)[None], reward=_row(reward),
                          terminated=_row(terminated, torch.bool),
                          truncated=_row(truncated, torch.bool),
                          final_obs=torch.from_numpy(final_obs)[None],
                          success=_row(success, torch.bool), episode_return=_row(ret),
                          episode_length=_row(length, torch.long), error=_row(error))

    def state_dict(self) -> dict:
        """ARAEnv.state_dict's layout: either env continues the other's episode."""
        return self.sim.state_dict()

    def load_state_dict(self, sd: dict) -> None:
        self.sim.load_state_dict(sd)


def _row(x: float | bool, dtype: torch.dtype = torch.float32) -> Tensor:
    """One env's value as the ``(1,)`` tensor of a :class:`StepOutput` field."""
    return torch.tensor([x], dtype=dtype)
