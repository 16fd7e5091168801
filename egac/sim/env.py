"""The batched ARA tracking environment (Fig. 6, Eq. 2, 35, settings 1-3; DESIGN.md §3).

One control step, for all envs at once:

    action a (n, 3) → commanded end-effector position p_cmd (``delta_position``: p_a + a)
    → IK (Eq. 17-19, projected into the reachable shell) → joint targets
    → computed-torque PD servo + Lagrangian dynamics, ``substeps`` physics steps
    → FK and Jacobian: the new p_a, ṗ_a.

Observation s = [p_a, ṗ_a, p_t] (9, body frame; the layout :mod:`egac.sim.obs` names),
reward r = −‖p_t − p_a‖ (Eq. 35); ``terminated`` when the error is within
``success_threshold``, ``truncated`` after ``max_episode_steps``. Done envs are reset in
the same step: ``obs`` is the first observation of the new episode and ``final_obs`` the
true last observation of the old one, which is what a TD target must bootstrap from on
truncation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from egac.sim import kinematics as kin
from egac.sim import rng
from egac.sim.config import DisturbanceConfig, EnvConfig, TargetConfig
from egac.sim.dynamics import ArmParams, physics_substeps, soa
from egac.sim.obs import OBS_DIM, observation
from egac.sim.targets import BaseSway, Target, sample_region

ACT_DIM = 3
RESET_MODES = ("auto", "indexed", "masked")
"""The ``reset`` argument of :class:`ARAEnv`: how done envs restart within a step."""


def _obs_soa(p_a: Tensor, v_a: Tensor, p_t: Tensor) -> Tensor:
    """:func:`egac.sim.obs.observation` as an ``(n, 9)`` view of (9, n) storage: inside a
    compiled step every row is written contiguously, which keeps the fused loop vectorised."""
    return torch.cat((p_a.T, v_a.T, p_t.T), 0).T


def check_action(action: Tensor, num_envs: int, device: torch.device, finite: bool) -> None:
    """Refuse an action that is not a floating-point ``(num_envs, 3)`` tensor on ``device``
    or, with ``finite``, holds NaN or inf (one host sync), naming what was wrong."""
    if not isinstance(action, Tensor):
        raise TypeError(f"action: expected a torch.Tensor of shape ({num_envs}, 3), "
                        f"got {type(action).__name__}")
    if action.shape != (num_envs, ACT_DIM):
        raise ValueError(f"action: expected shape ({num_envs}, {ACT_DIM}) "
                         f"(num_envs, 3), got {tuple(action.shape)}")
    if not action.is_floating_point():
        raise TypeError(f"action: expected a floating-point tensor, got {action.dtype}")
    if action.device != device:
        raise ValueError(f"action: expected a tensor on {device} (the env's device), "
                         f"got one on {action.device}; move it with .to('{device}')")
    if finite:
        bad = ~torch.isfinite(action).all(-1)
        if bool(bad.any()):
            idx = bad.nonzero().flatten().tolist()
            shown = idx[:10] + (["..."] if len(idx) > 10 else [])
            raise ValueError(f"action: non-finite (NaN or inf) values in envs {shown}; "
                             "the env state was left unchanged")


@dataclass
class StepOutput:
    """What :meth:`ARAEnv.step` returns; every field has leading dimension ``num_envs``."""

    obs: Tensor
    """(n, 9) next observation, already the first of a new episode where done."""
    reward: Tensor
    """(n,) Eq. 35."""
    terminated: Tensor
    """(n,) bool: the episode ended in success (no bootstrap)."""
    truncated: Tensor
    """(n,) bool: the episode hit the time limit (bootstrap from ``final_obs``)."""
    final_obs: Tensor
    """(n, 9) the true next observation (== ``obs`` where not done)."""
    success: Tensor
    """(n,) bool: error within the success threshold after this step."""
    episode_return: Tensor
    """(n,) return of the episode that just ended (valid where terminated | truncated)."""
    episode_length: Tensor
    """(n,) length of the episode that just ended (valid where terminated | truncated)."""
    error: Tensor
    """(n,) tracking error ‖p_t − p_a‖ after this step (before any reset)."""

    @property
    def done(self) -> Tensor:
        return self.terminated | self.truncated


class ARAEnv:
    """Batched airborne-robotic-arm target tracking, all state on ``device``.

    Args:
        env_cfg, target_cfg, disturbance_cfg: the configs (validated here).
        device: where every tensor lives from creation on.
        seed: seeds the env's own generator; same seed, same trajectory, bit for bit on CPU.
        reset: how done envs are reset within the step: ``auto`` (default) gathers them by
            index on CPU (:meth:`_reset_indexed`) and masks over all envs elsewhere
            (:meth:`_reset_masked`, no host sync); ``indexed`` or ``masked`` forces one, so
            tests can run the CUDA path on CPU. Both reset the same envs to the same
            episodes; on CPU a reset env's start differs in the last float32 bit (the start's
            IK runs on all envs or on the done ones, and vectorised atan2 rounds apart).
        seeds, env_ids: optional per-env seeds and counter ids, ``num_envs`` ints each
            (default: ``seed`` and ``0 .. num_envs-1`` for every env). Env ``i`` draws its
            resets as a solo env seeded ``seeds[i]`` draws those of its env ``env_ids[i]``
            (:func:`egac.sim.rng.uniform` is a pure function of both), so one env of
            K × n envs can hold K independent members (egac/population/env.py).
    """

    obs_dim = OBS_DIM
    act_dim = ACT_DIM

    def __init__(
        self,
        env_cfg: EnvConfig | None = None,
        target_cfg: TargetConfig | None = None,
        disturbance_cfg: DisturbanceConfig | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
        dtype: torch.dtype = torch.float32,
        reset: str = "auto",
        seeds: Sequence[int] | None = None,
        env_ids: Sequence[int] | None = None,
    ):
        self.cfg = env_cfg = env_cfg or EnvConfig()
        target_cfg = target_cfg or TargetConfig()
        disturbance_cfg = disturbance_cfg or DisturbanceConfig()
        env_cfg.validate()
        target_cfg.validate()
        disturbance_cfg.validate()
        # Resolved through a tensor so "cuda" becomes "cuda:0", as tensors report it.
        self.device = torch.empty(0, device=device).device
        self.dtype = dtype
        self.num_envs = n = int(env_cfg.num_envs)
        self.action_bound = float(env_cfg.action_bound)
        self.control_dt = float(env_cfg.control_dt)
        self.target_cfg = target_cfg
        self.params = ArmParams.from_config(env_cfg.dynamics, env_cfg.servo)
        self.target = Target(target_cfg)
        self.sway = BaseSway(disturbance_cfg)
        self._h = self.control_dt / env_cfg.substeps
        self._substeps = int(env_cfg.substeps)
        self._integrator = env_cfg.integrator
        self._delta = env_cfg.action_mode == "delta_position"
        self._threshold = float(env_cfg.success_threshold)
        self._max_steps = int(env_cfg.max_episode_steps)
        self._terminate = bool(env_cfg.terminate_on_success)
        self.check_finite = True
        """Refuse NaN/inf actions (one host sync per step; turn off in benchmarks)."""
        self.seed = int(seed)
        self._env_ids = torch.arange(n, device=self.device, dtype=torch.long)
        self._counter_ids = self._per_env("env_ids", env_ids, self._env_ids)
        self._seeds = self._per_env("seeds", seeds, None)
        self._g_nominal = torch.tensor([0.0, 0.0, -self.params.gravity], device=self.device,
                                       dtype=dtype)
        self._sway_amp = torch.tensor(self.sway.amplitude, device=self.device, dtype=dtype)
        self._pre_fn, self._physics_fn, self._post_fn = self._pre, self._physics, self._post
        if reset not in RESET_MODES:
            raise ValueError(f"reset: must be one of {', '.join(RESET_MODES)}, got {reset!r}")
        masked = reset == "masked" or (reset == "auto" and self.device.type != "cpu")
        self._reset = self._reset_masked if masked else self._reset_indexed
        if env_cfg.compile:
            self._pre_fn, self._physics_fn, self._post_fn = (
                torch.compile(f, fullgraph=True, dynamic=False)
                for f in (self._pre, self._physics, self._post)
            )
            if masked:
                self._reset = torch.compile(self._reset_masked, fullgraph=True, dynamic=False)
        self._reset_all()

    # ------------------------------------------------------------------ state
    _STATE = ("q", "qd", "t", "steps", "ep_return", "target_params", "sway_params", "episode")

    def _state(self) -> tuple[Tensor, ...]:
        return tuple(getattr(self, k) for k in self._STATE)

    def _per_env(self, name: str, values: Sequence[int] | None, default: Tensor | None
                 ) -> Tensor | None:
        """``values`` as an int64 ``(num_envs,)`` tensor on the device (``default`` if None)."""
        if values is None:
            return default
        t = torch.as_tensor(values, dtype=torch.long, device=self.device)
        if t.shape != (self.num_envs,):
            raise ValueError(f"{name}: expected {self.num_envs} ints (env.num_envs), got "
                             f"shape {tuple(t.shape)}")
        return t

    def _initial(self, episode: Tensor, env_ids: Tensor | None = None):
        """Fresh arm joints (at rest, reaching a point of the target region), target and
        sway parameters of episode number ``episode`` ``(k,)`` of envs ``env_ids`` (all): the
        envs' positions in the batch, mapped to their seeds and counter ids."""
        k_t = self.target.num_uniforms
        ids = self._counter_ids if env_ids is None else self._counter_ids[env_ids]
        seed: int | Tensor = self.seed
        if self._seeds is not None:
            seed = self._seeds if env_ids is None else self._seeds[env_ids]
        u = rng.uniform(seed, ids, episode, 3 + k_t + self.sway.num_params, self.dtype)
        q0 = kin.ik(sample_region(self.target_cfg, u[:, :3]))[0][:, :3]
        tp = self.target.sample(u[:, 3 : 3 + k_t])
        sp = self.sway.sample(u[:, 3 + k_t :])
        return q0, tp, sp

    def _reset_all(self) -> None:
        n, dev, dt = self.num_envs, self.device, self.dtype
        self.episode = torch.zeros(n, device=dev, dtype=torch.long)
        q0, tp, sp = self._initial(self.episode)
        self.q, self.target_params, self.sway_params = soa(q0), soa(tp), soa(sp)
        self.qd = soa(torch.zeros(n, 3, device=dev, dtype=dt))
        self.t = torch.zeros(n, device=dev, dtype=dt)
        self.steps = torch.zeros(n, device=dev, dtype=torch.long)
        self.ep_return = torch.zeros(n, device=dev, dtype=dt)

    def reset(self, seed: int | None = None) -> Tensor:
        """Reset every env (optionally reseeding); returns the first observation ``(n, 9)``."""
        if seed is not None:
            if self._seeds is not None:
                raise ValueError("seed: this env has per-env seeds (seeds=); build a new env "
                                 "to change them")
            self.seed = int(seed)
        self._reset_all()
        return self.observe()

    def _target_and_gravity(self, tparams: Tensor, sparams: Tensor, t: Tensor):
        """Target position in the body frame and apparent gravity ``(n, 3)`` at time ``t``."""
        p_t = self.target.position(tparams, t)
        if not self.sway.enabled:
            return p_t, None
        d, dd = self.sway.displacement_and_accel(sparams, t, self._sway_amp)
        return p_t - d, self._g_nominal - dd

    def _observe(self, q: Tensor, qd: Tensor, tparams: Tensor, sparams: Tensor, t: Tensor):
        p_a, v_a = kin.ee_state(q, qd)
        p_t, _ = self._target_and_gravity(tparams, sparams, t)
        return p_a, v_a, p_t

    def observe(self) -> Tensor:
        """The current observation [p_a, ṗ_a, p_t] ``(n, 9)``."""
        return observation(*self._observe(self.q, self.qd, self.target_params,
                                          self.sway_params, self.t))

    # ------------------------------------------------------------------- step
    def _check_action(self, action: Tensor) -> Tensor:
        check_action(action, self.num_envs, self.device, self.check_finite)
        return action.to(self.dtype)

    def _pre(self, q, qd, t, tparams, sparams, action):
        """Action → joint targets (IK) and the apparent gravity held over the step.

        Works coordinate by coordinate and returns (n, 3) views of (3, n) storage, so the
        compiled form is a single vectorised loop (see :func:`egac.sim.dynamics.soa`).
        """
        a = action.clamp(-self.action_bound, self.action_bound)
        q1, q2, q3 = q.unbind(-1)
        ax, ay, az = a.unbind(-1)
        px, py, pz = kin.ee_position_components(q1, q2, q3)
        if not self._delta:
            # Eq. 2 read literally: a is an end-effector acceleration over one period.
            _, jac = kin.point_jacobian(q, kin.L2, kin.L3)
            vx, vy, vz = (jac @ qd.unsqueeze(-1)).squeeze(-1).unbind(-1)
            dt = self.control_dt
            px, py, pz = px + vx * dt, py + vy * dt, pz + vz * dt
            ax, ay, az = 0.5 * dt * dt * ax, 0.5 * dt * dt * ay, 0.5 * dt * dt * az
        t1, t2, t3, _ = kin.ik_components(px + ax, py + ay, pz + az, theta1_fallback=q1)
        q_target = torch.stack((t1, t2, t3), 0).T
        # The base acceleration is held over the control step (evaluated at its middle).
        if not self.sway.enabled:
            return q_target, None
        _, g_vec = self._target_and_gravity(tparams, sparams, t + 0.5 * self.control_dt)
        return q_target, soa(g_vec)

    def _physics(self, q, qd, q_target, g_vec):
        return physics_substeps(q, qd, q_target, g_vec, self.params, self._h, self._substeps,
                                self._integrator)

    def _post(self, q, qd, t, steps, ep_return, tparams, sparams):
        """Reward (Eq. 35), success and time limit after the physics, before any reset."""
        t = t + self.control_dt
        steps = steps + 1
        p_a, v_a, p_t = self._observe(q, qd, tparams, sparams, t)
        error = (p_t - p_a).norm(dim=-1)
        reward = -error  # Eq. 35
        success = error <= self._threshold
        terminated = success & self._terminate
        truncated = (steps >= self._max_steps) & ~terminated
        final_obs = _obs_soa(p_a, v_a, p_t)
        ep_return = ep_return + reward
        # Separate copies for the state (reset in place below) and for StepOutput; made here
        # so that the compiled step writes them in its one fused loop.
        state = (t, steps.clone(), ep_return.clone(), final_obs.clone())
        out = (final_obs, reward, terminated, truncated, success, ep_return, steps, error)
        return state, out

    def _reset_masked(self, done, q, qd, t, steps, ep_return, tparams, sparams, episode,
                      final_obs):
        """Same-step auto-reset by masks over all envs (no host sync; the CUDA path)."""
        episode = episode + done.long()
        q0, tp, sp = self._initial(episode)
        m = done.unsqueeze(-1)
        zero = torch.zeros_like(t)
        q = torch.where(m, q0, q)
        qd = torch.where(m, torch.zeros_like(qd), qd)
        t = torch.where(done, zero, t)
        steps = torch.where(done, torch.zeros_like(steps), steps)
        ep_return = torch.where(done, zero, ep_return)
        tparams = torch.where(m, tp, tparams)
        sparams = torch.where(m, sp, sparams)
        obs = torch.where(m, observation(*self._observe(q, qd, tparams, sparams, t)),
                          final_obs)
        return (q, qd, t, steps, ep_return, tparams, sparams, episode), obs

    def _reset_indexed(self, done, q, qd, t, steps, ep_return, tparams, sparams, episode,
                       final_obs):
        """Same-step auto-reset of just the done envs, gathered by index (the CPU path).

        Episodes end every few to 256 steps, so sampling fresh starts for only those envs
        costs a small fraction of sampling them for all; on CPU the index lookup is no
        device sync. ``final_obs`` here is the post step's copy; it becomes ``obs``.
        """
        state = (q, qd, t, steps, ep_return, tparams, sparams, episode)
        idx = done.nonzero().squeeze(-1)
        if idx.numel() == 0:
            return state, final_obs
        # Every tensor here is this step's own (the post step made fresh copies) or the
        # env's internal state, so the reset writes in place.
        episode[idx] += 1
        q0, tp, sp = self._initial(episode[idx], self._env_ids[idx])
        q[idx] = q0
        qd[idx] = 0.0
        t[idx] = 0.0
        steps[idx] = 0
        ep_return[idx] = 0.0
        tparams[idx] = tp
        sparams[idx] = sp
        obs = final_obs
        obs[idx] = observation(*self._observe(q0, qd[idx], tp, sp, t[idx]))
        return (q, qd, t, steps, ep_return, tparams, sparams, episode), obs

    def step(self, action: Tensor) -> StepOutput:
        """Advance every env by one control step with ``action`` ``(n, 3)``.

        Actions are clipped to ±``action_bound`` (setting 6) and commanded positions outside
        the reachable shell are projected into it; a wrong shape, dtype or device, or a
        non-finite value, raises before any state changes.
        """
        a = soa(self._check_action(action))
        q, qd, t, steps, ep_return, tparams, sparams, episode = self._state()
        q_target, g_vec = self._pre_fn(q, qd, t, tparams, sparams, a)
        q, qd = self._physics_fn(q, qd, q_target, g_vec)
        (t, steps, ep_return, obs), out = self._post_fn(q, qd, t, steps, ep_return, tparams,
                                                        sparams)
        final_obs, reward, terminated, truncated, success, ep_ret, ep_len, error = out
        done = terminated | truncated
        new, obs = self._reset(done, q, qd, t, steps, ep_return, tparams, sparams, episode,
                               obs)
        for k, v in zip(self._STATE, new, strict=True):
            setattr(self, k, v)
        return StepOutput(obs=obs, reward=reward, terminated=terminated, truncated=truncated,
                          final_obs=final_obs, success=success, episode_return=ep_ret,
                          episode_length=ep_len, error=error)

    # ---------------------------------------------------------- checkpointing
    def state_dict(self) -> dict:
        """Everything needed to continue bit for bit: arm, episode clocks, targets, counters."""
        sd = {k: getattr(self, k).clone() for k in self._STATE}
        sd.update(seed=self.seed, num_envs=self.num_envs)
        return sd

    def load_state_dict(self, sd: dict) -> None:
        if int(sd["num_envs"]) != self.num_envs:
            raise ValueError(f"env state was saved with env.num_envs={sd['num_envs']}, "
                             f"this env has env.num_envs={self.num_envs}")
        for k in self._STATE:
            cur = getattr(self, k)
            if sd[k].shape != cur.shape:
                raise ValueError(f"env state '{k}' has shape {tuple(sd[k].shape)}, "
                                 f"expected {tuple(cur.shape)} (different target/disturbance?)")
            setattr(self, k, sd[k].to(device=self.device, dtype=cur.dtype).clone())
        self.seed = int(sd["seed"])
