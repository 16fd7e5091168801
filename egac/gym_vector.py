"""Any gymnasium env with a Box action space, as the batched env the trainer steps.

:class:`GymVectorEnv` runs ``num_envs`` copies of one gymnasium id in a
``gymnasium.vector.SyncVectorEnv`` and hands back what :class:`egac.sim.env.ARAEnv` hands
back: a :class:`~egac.sim.env.StepOutput` of torch tensors on the configured device, so the
trainer, the replay buffer and the learners run on it unchanged (``env=gym env.id=...``).

Auto-reset: ``AutoresetMode.SAME_STEP``, the ARA's own convention. An env whose episode
ends is reset inside the same ``step``: ``obs`` is the new episode's first observation and
``final_obs`` the true last one (from ``info["final_obs"]``), which the trainer stores as the
next state, bootstrapping from it on truncation. (Under gymnasium's default ``NEXT_STEP``
the step after an episode's end would be a reset without a transition, which the trainer's
one-transition-per-step loop would have to skip.)

Actions: the learners act in [−1, 1] per dimension (``action_bound`` = 1) and the adapter
maps that linearly onto the env's Box [low, high], as Stable-Baselines3 does; the replay
buffer holds the normalised actions, as SB3's does. So a Box need not be symmetric, but its
bounds must be finite. ``success`` is ``info["is_success"]`` of the ended episode where the
env reports one (SB3's convention), else False; the error of :class:`StepOutput` (the ARA's
tracking error) is NaN.

Seeding: the first ``reset`` seeds env ``i`` with ``seed + i`` (gymnasium's vector
convention); later resets continue each env's own generator, so a seeded run repeats its
episodes exactly. A gymnasium env's internal state cannot be saved in general, so a
checkpoint records where the run was (``state_dict``), and :meth:`load_state_dict` starts
new episodes from a seed derived from the run's seed and that step: a resumed gym run
continues, but not exactly as the uninterrupted one would (the trainer warns).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torch import Tensor

from egac.checks import ConfigError
from egac.sim.env import StepOutput


def check_spaces(env_id: str, obs_space: gym.Space, act_space: gym.Space,
                 max_episode_steps: int | None, key: str = "env.id") -> None:
    """Raise :class:`ConfigError` naming ``key`` and why, unless egac's learners can train on
    these spaces: flat float Boxes, the action Box with finite bounds, and a time limit."""
    def refuse(why: str) -> None:
        raise ConfigError(f"{key}: {env_id} cannot be trained by egac: {why}")

    if not isinstance(act_space, spaces.Box):
        refuse(f"its action space is {act_space}, not a Box; egac's learners (DDPG, TD3, "
               "SAC) act in continuous Box spaces only")
    if len(act_space.shape) != 1:
        refuse(f"its action Box has shape {act_space.shape}; the learners need a flat one "
               "(act_dim,)")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        refuse(f"its action Box is unbounded (low {act_space.low}, high {act_space.high}); "
               "the learners' tanh outputs are scaled onto finite bounds")
    if not np.all(act_space.low < act_space.high):
        refuse(f"its action Box is empty in some dimension (low {act_space.low}, "
               f"high {act_space.high})")
    if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
        refuse(f"its observation space is {obs_space}; the learners need a flat Box "
               "(obs_dim,)")
    if max_episode_steps is None:
        refuse("it registers no time limit (max_episode_steps); egac's episodes, and the "
               "final evaluation's, end at one")


class GymVectorEnv:
    """``num_envs`` copies of gymnasium env ``env_id`` behind :class:`ARAEnv`'s interface.

    Args:
        env_id: a registered gymnasium id (``env.id``), e.g. ``Pendulum-v1``.
        num_envs: copies stepped together (``env.num_envs``).
        seed: env ``i`` is first reset with ``seed + i``.
        device: where the tensors handed back live.

    ``reset() -> obs (n, obs_dim)``; ``step(action (n, act_dim) in [−1, 1]) -> StepOutput``.
    Raises :class:`ConfigError` (naming ``env.id``) for spaces egac cannot train on.
    """

    def __init__(self, env_id: str, num_envs: int, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        self.id = env_id
        self.num_envs = n = int(num_envs)
        self.seed = int(seed)
        self.device = torch.device(device)
        probe = gym.make(env_id)
        try:
            spec = probe.spec
            check_spaces(env_id, probe.observation_space, probe.action_space,
                         spec.max_episode_steps if spec else None)
        finally:
            probe.close()
        self.envs = SyncVectorEnv([lambda: gym.make(env_id) for _ in range(n)],
                                  autoreset_mode=AutoresetMode.SAME_STEP)
        box = self.envs.single_action_space
        self.obs_dim = int(self.envs.single_observation_space.shape[0])
        self.act_dim = int(box.shape[0])
        self.action_bound = 1.0
        self.max_episode_steps = int(spec.max_episode_steps)
        self._low = box.low.astype(np.float64)
        self._half_range = (box.high.astype(np.float64) - self._low) / 2.0
        self._act_dtype = box.dtype
        self._return = np.zeros(n)
        self._length = np.zeros(n, dtype=np.int64)
        self.steps = 0
        """Vector steps taken since construction (a checkpoint records it)."""
        self._obs: Tensor | None = None

    def _tensor(self, x: np.ndarray, dtype: torch.dtype = torch.float32) -> Tensor:
        return torch.as_tensor(np.asarray(x), dtype=dtype).to(self.device)

    def reset(self, seed: int | None = None) -> Tensor:
        """Reset every env, env ``i`` with ``(seed or the env's seed) + i``: ``(n, obs_dim)``."""
        obs, _ = self.envs.reset(seed=self.seed if seed is None else int(seed))
        self._return[:] = 0.0
        self._length[:] = 0
        self._obs = self._tensor(obs)
        return self._obs

    def observe(self) -> Tensor:
        """The current observations ``(n, obs_dim)`` (the last ``reset`` or ``step``'s)."""
        if self._obs is None:
            raise RuntimeError("GymVectorEnv.observe: call reset() first")
        return self._obs

    def env_action(self, action: Tensor) -> np.ndarray:
        """Learner actions in [−1, 1] (clipped there) mapped onto the Box [low, high]."""
        a = action.detach().to("cpu", torch.float64).numpy().clip(-1.0, 1.0)
        return (self._low + (a + 1.0) * self._half_range).astype(self._act_dtype)

    def step(self, action: Tensor) -> StepOutput:
        """Step every env once; ended episodes are reset in the same step (module doc)."""
        if tuple(action.shape) != (self.num_envs, self.act_dim):
            raise ValueError(f"action: expected shape ({self.num_envs}, {self.act_dim}) "
                             f"(num_envs, act_dim), got {tuple(action.shape)}")
        obs, reward, terminated, truncated, info = self.envs.step(self.env_action(action))
        self.steps += 1
        done = terminated | truncated
        final_obs = obs
        success = np.zeros(self.num_envs, dtype=bool)
        self._return += reward
        self._length += 1
        ep_return, ep_length = self._return.copy(), self._length.copy()
        if done.any():
            final_obs = obs.copy()
            ended = np.flatnonzero(done)
            for i in ended:
                final_obs[i] = info["final_obs"][i]
            final_info = info.get("final_info", {})
            if "is_success" in final_info:
                success = done & final_info["_is_success"] & final_info["is_success"].astype(bool)
            self._return[ended] = 0.0
            self._length[ended] = 0
        self._obs = self._tensor(obs)
        return StepOutput(
            obs=self._obs,
            reward=self._tensor(reward),
            terminated=self._tensor(terminated, torch.bool),
            truncated=self._tensor(truncated, torch.bool),
            final_obs=self._obs if final_obs is obs else self._tensor(final_obs),
            success=self._tensor(success, torch.bool),
            episode_return=self._tensor(ep_return),
            episode_length=self._tensor(ep_length, torch.long),
            error=torch.full((self.num_envs,), torch.nan, device=self.device),
        )

    def state_dict(self) -> dict[str, Any]:
        """Where the run was, not the envs' internal state (a gymnasium env has no general
        way to save it): id, ``num_envs``, seed and the step count."""
        return {"kind": "gym", "id": self.id, "num_envs": self.num_envs, "seed": self.seed,
                "steps": self.steps}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Check that ``sd`` is this env's and start new episodes from a seed derived from
        the run's seed and its step count: a resumed run repeats itself, but it does not
        continue the episodes in progress at the checkpoint."""
        if sd.get("kind") != "gym" or sd.get("id") != self.id:
            raise ValueError(f"env state was saved for {sd.get('id', 'the ARA')!r}, this "
                             f"run's env.id is {self.id!r}")
        if int(sd["num_envs"]) != self.num_envs:
            raise ValueError(f"env state was saved with env.num_envs={sd['num_envs']}, "
                             f"this env has env.num_envs={self.num_envs}")
        self.steps = int(sd["steps"])
        seed = np.random.SeedSequence([int(sd["seed"]), self.steps]).generate_state(1)[0]
        self.reset(seed=int(seed))

    def close(self) -> None:
        self.envs.close()
