"""Batched episode rollouts of a policy on held-out episodes of the training task.

A policy is any callable ``obs (n, 9) -> action (n, 3)``: a trained learner's deterministic
policy (:func:`deterministic_policy`: ``act(..., explore=False)``, no noise, no guide),
uniform random actions (:func:`random_policy`, what a learner must beat) or the paper's
encourager alone (:class:`egac.algos.guide.Encourager`, Eq. 12). :func:`rollout` steps a
batch of envs until each has finished ``episodes_per_env`` consecutive episodes and
returns what each episode scored; :func:`evaluation_env` makes that batch from a training
config with its own seed, so the episodes (starts, targets) differ from every training
run's and are the same for every policy compared on them::

    env = evaluation_env(cfg, num_envs=64)
    trained = rollout(deterministic_policy(trainer.learner, trainer.global_step), env)
    baseline = rollout(random_policy(cfg.env.action_bound), evaluation_env(cfg, 64))
    trained.summary()   # {"success": 0.97, "length": 9.1, "return": -3.2, "error": 0.04}

On a gymnasium env (``env.kind=gym``) the same functions run on a
:class:`~egac.gym_vector.GymVectorEnv` (:func:`evaluation_env` makes one), policies act in
[−1, 1] per dimension, and the error is NaN; the encourager, an ARA controller, is not
among the baselines there.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pandas as pd
import torch
from torch import Tensor

from egac.algos.guide import Encourager, EncouragerConfig
from egac.config import Config
from egac.gym_vector import GymVectorEnv
from egac.sim.env import ACT_DIM, ARAEnv

Policy = Callable[[Tensor], Tensor]
"""``obs (n, 9) -> action (n, 3)``, in the env's action units (±``action_bound``)."""

EVAL_SEED = 10_007
"""Env seed of evaluation episodes: unlike any training seed, so they are held out."""


@dataclass
class Episodes:
    """What :func:`rollout` recorded; each field ``(num_envs, episodes_per_env)``, episode
    ``j`` of env ``i`` at ``[i, j]`` (NaN / False where an env did not finish it)."""

    returns: Tensor
    """Eq. 35 return of each episode (float)."""
    lengths: Tensor
    """Steps of each episode (float, so that means need no cast)."""
    success: Tensor
    """Whether the episode reached the success threshold (bool)."""
    final_error: Tensor
    """Tracking error ‖p_t − p_a‖ [m] at the episode's last step (float)."""

    def summary(self) -> dict[str, float]:
        """Means over every episode: ``success`` (rate), ``length``, ``return``, ``error``
        (at the episode's end)."""
        return {"success": self.success.flatten().float().mean().item(),
                "length": self.lengths.flatten().mean().item(),
                "return": self.returns.flatten().mean().item(),
                "error": self.final_error.flatten().mean().item()}

    def to_frame(self) -> pd.DataFrame:
        """One row per episode: env, episode, return, length, success, final_error."""
        n, k = self.returns.shape
        return pd.DataFrame({
            "env": torch.arange(n).repeat_interleave(k).numpy(),
            "episode": torch.arange(k).repeat(n).numpy(),
            "return": self.returns.flatten().cpu().numpy(),
            "length": self.lengths.flatten().cpu().numpy(),
            "success": self.success.flatten().cpu().numpy(),
            "final_error": self.final_error.flatten().cpu().numpy(),
        })


def evaluation_env(cfg: Config, num_envs: int, seed: int = EVAL_SEED,
                   device: str | torch.device = "cpu", **env_changes: Any
                   ) -> ARAEnv | GymVectorEnv:
    """``num_envs`` envs of the training task of ``cfg`` (its env, target and disturbance
    configs, ``env_changes`` applied, e.g. ``compile=False``) seeded with ``seed``; for
    ``env.kind=gym``, ``num_envs`` copies of ``env.id`` (``env_changes`` are the ARA's)."""
    if cfg.env.kind == "gym":
        return GymVectorEnv(cfg.env.id, num_envs, seed, device)
    env_cfg = dataclasses.replace(cfg.env, num_envs=num_envs, **env_changes)
    env = ARAEnv(env_cfg, cfg.target, cfg.disturbance, device=device, seed=seed)
    env.check_finite = False  # a host sync per step; the policies compared are finite
    return env


@torch.no_grad()
def rollout(policy: Policy, env: ARAEnv | GymVectorEnv, episodes_per_env: int = 1
            ) -> Episodes:
    """Reset ``env`` and step every env with ``policy`` until each has finished
    ``episodes_per_env`` consecutive episodes (at most ``episodes_per_env ·
    max_episode_steps`` steps: the time limit ends every episode).

    A policy with a ``reset(done (n,) bool)`` method (the encourager's memory of the last
    error) is told after every step which envs start a new episode.
    """
    n, k = env.num_envs, episodes_per_env
    returns = torch.full((n, k), torch.nan, device=env.device)
    lengths = torch.full((n, k), torch.nan, device=env.device)
    error = torch.full((n, k), torch.nan, device=env.device)
    success = torch.zeros((n, k), dtype=torch.bool, device=env.device)
    count = torch.zeros(n, dtype=torch.long, device=env.device)
    slot = torch.arange(k, device=env.device)
    reset = getattr(policy, "reset", None)
    limit = (env.max_episode_steps if isinstance(env, GymVectorEnv)
             else env.cfg.max_episode_steps)
    obs = env.reset()
    for _ in range(k * limit):
        out = env.step(policy(obs))
        if reset is not None:
            reset(out.done)
        # The episode each env just finished goes to its column `count`, while it has one.
        new = (out.done & (count < k)).unsqueeze(1) & (slot == count.unsqueeze(1))
        returns = torch.where(new, out.episode_return.float().unsqueeze(1), returns)
        lengths = torch.where(new, out.episode_length.float().unsqueeze(1), lengths)
        error = torch.where(new, out.error.unsqueeze(1), error)
        success |= new & out.success.unsqueeze(1)
        count += out.done.long()
        if bool((count >= k).all()):
            break
        obs = out.obs
    return Episodes(returns, lengths, success, error)


def random_policy(bound: float, seed: int = 0, act_dim: int = ACT_DIM) -> Policy:
    """Uniform actions in ±``bound`` from a generator of its own (seeded ``seed``), so that
    its draws are the same whatever else runs."""
    g = torch.Generator().manual_seed(seed)
    return lambda obs: ((torch.rand(obs.shape[0], act_dim, generator=g) * 2 - 1) * bound
                        ).to(obs.device)


class _Deterministic:
    """``learner.act(obs, step, explore=False)``, told of episode ends (``reset``) where the
    learner's evaluation keeps a memory (a residual guide's encourager)."""

    def __init__(self, learner: Any, step: int) -> None:
        self.learner, self.step = learner, step
        self.reset = learner.eval_reset

    def __call__(self, obs: Tensor) -> Tensor:
        return self.learner.act(obs, self.step, explore=False)


def deterministic_policy(learner: Any, step: int) -> Policy:
    """A learner's policy without exploration (``act(obs, step, explore=False)``: no noise,
    and for Eg-ac no guide; a residual guide's policy is a^E + r), at training step ``step``."""
    if hasattr(learner, "eval_reset"):
        return _Deterministic(learner, step)
    return lambda obs: learner.act(obs, step, explore=False)


def compare_with_baselines(cfg: Config, learner: Any, step: int, episodes: int,
                           device: str | torch.device = "cpu") -> dict[str, dict[str, float]]:
    """The trained policy alone (:func:`deterministic_policy`), uniform random actions and
    the encourager alone, each on the same ``episodes`` held-out episodes of ``cfg``'s task
    (one per env, :data:`EVAL_SEED`): ``{"policy" | "random" | "encourager":
    Episodes.summary()}``; on a gymnasium env the policy and random only (module doc).

    The encourager uses the learner's θᴱ where it has one (Eg-ac), else the paper's
    defaults. The envs run uncompiled: a compile for a new batch shape would cost far
    more than these few hundred steps.
    """
    if cfg.env.kind == "gym":
        env = evaluation_env(cfg, episodes, device=device)
        try:
            return {name: rollout(policy, env).summary() for name, policy in (
                ("policy", deterministic_policy(learner, step)),
                ("random", random_policy(env.action_bound, act_dim=env.act_dim)))}
        finally:
            env.close()
    theta = getattr(getattr(cfg.algo, "encourager", None), "theta_e", None)
    enc_cfg = EncouragerConfig(theta_e=list(theta)) if theta is not None else EncouragerConfig()
    bound = cfg.env.action_bound
    policies: dict[str, Policy] = {
        "policy": deterministic_policy(learner, step),
        "random": random_policy(bound),
        "encourager": Encourager(enc_cfg, bound),
    }
    return {name: rollout(policy, evaluation_env(cfg, episodes, device=device,
                                                 compile=False)).summary()
            for name, policy in policies.items()}
