"""The same computation on two devices: how far apart the results are.

Run on a machine with a GPU (benchmarks/gpu_check.sh, tests/test_cuda.py), this compares
the CUDA path with the CPU path that every CPU test pins down: one simulator step, a
seeded batch of episodes with auto-resets, and the updates of each learner from the same
initial state on the same batches. Each function returns plain numbers — the largest
absolute difference of each part — for a JSON record or a test's assertion. On one
device (``"cpu"`` vs ``"cpu"``) every difference is exactly zero, which the CPU tests check.

Floating-point results differ between devices to rounding (other kernels, other summation
orders, other transcendental implementations): a sim step to ~1e-7, a 256-step episode
batch to the chaos of the arm's dynamics; an update to ~1e-6.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import Tensor

from egac.algos import DDPG, SAC, TD3, DDPGConfig, SACConfig, TD3Config
from egac.algos.egac import EgAC, EgACConfig
from egac.algos.functional import mode
from egac.buffer import Batch
from egac.sim.config import EnvConfig, TargetConfig
from egac.sim.env import ARAEnv
from egac.trainer import float_tensors

LEARNERS: dict[str, tuple[type, type]] = {
    "ddpg": (DDPG, DDPGConfig), "td3": (TD3, TD3Config), "sac": (SAC, SACConfig),
    "egac": (EgAC, EgACConfig),
}
SMALL_NETS: dict[str, Any] = dict(actor_hidden=[64, 64], critic_state_hidden=[64],
                                  critic_action_hidden=[64], critic_joint_hidden=[64],
                                  batch_size=64, learning_starts=64, buffer_size=1000)


def _max_diff(a: Tensor, b: Tensor) -> float:
    return float((a.detach().cpu().double() - b.detach().cpu().double()).abs().max())


def _actions(n: int, steps: int, seed: int, bound: float) -> list[Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [(2 * torch.rand(n, 3, generator=g) - 1) * bound for _ in range(steps)]


def sim_parity(device_a: str, device_b: str, num_envs: int = 256, steps: int = 256,
               seed: int = 0) -> dict[str, float]:
    """One step, then ``steps`` steps of a seeded batch of random actions (auto-resets
    included) on both devices: the largest |difference| of the first step's observation,
    of the observations over all steps, of the rewards, and how many done flags differ."""
    cfg = EnvConfig(num_envs=num_envs)
    envs = [ARAEnv(cfg, TargetConfig(), device=d, seed=seed) for d in (device_a, device_b)]
    obs = [e.reset() for e in envs]
    out: dict[str, float] = {"reset_obs": _max_diff(obs[0], obs[1])}
    obs_diff = reward_diff = 0.0
    done_mismatch = 0
    for i, action in enumerate(_actions(num_envs, steps, seed, cfg.action_bound)):
        a, b = (e.step(action.to(e.device)) for e in envs)
        if i == 0:
            out["first_step_obs"] = _max_diff(a.obs, b.obs)
        obs_diff = max(obs_diff, _max_diff(a.obs, b.obs))
        reward_diff = max(reward_diff, _max_diff(a.reward, b.reward))
        done_mismatch += int((a.done.cpu() != b.done.cpu()).sum())
    out.update(episode_obs=obs_diff, episode_reward=reward_diff,
               done_mismatches=float(done_mismatch))
    return out


def _batch(seed: int, n: int, device: str) -> Batch:
    g = torch.Generator().manual_seed(seed)
    b = Batch(obs=0.1 * torch.randn(n, 9, generator=g),
              action=(torch.rand(n, 3, generator=g) * 2 - 1) * 0.05,
              reward=-torch.rand(n, generator=g),
              next_obs=0.1 * torch.randn(n, 9, generator=g),
              terminated=(torch.rand(n, generator=g) < 0.3).float())
    return Batch(**{f.name: getattr(b, f.name).to(device) for f in dataclasses.fields(b)})


def update_parity(algo: str, device_a: str, device_b: str, compile: bool = False,
                  updates: int = 3, seed: int = 0) -> dict[str, float]:
    """``updates`` updates of ``algo`` from the same initial state (built from ``seed`` on
    the CPU, then moved) on the same batches: the largest |difference| of each metric and
    of every learner tensor after them. Dropout off: its masks differ across devices."""
    cls, cfg_cls = LEARNERS[algo]
    learners = [cls(9, 3, 0.05, cfg_cls(**SMALL_NETS, compile=compile), device=d, seed=seed)
                for d in (device_a, device_b)]
    inner = [getattr(x, "ddpg", x) for x in learners]  # Eg-ac's update is its DDPG's
    # Generators of two device types draw different numbers from one seed, so what the
    # update draws (TD3's smoothing, SAC's samples, Eg-ac's η) is drawn once, on device_a
    # (update_args), and the same tensors go into both updates.
    out: dict[str, float] = {}
    for i in range(updates):
        args = inner[0].update_args(_batch(seed + i, 64, device_a), 100 + i)
        moved = tuple(x.to(device_b) if isinstance(x, Tensor) else x for x in args)
        metrics = []
        for learner, a in zip(inner, (args, moved), strict=True):
            for net in learner.networks.values():
                mode(net, True)
            metrics.append(learner._step(*a))
        for k in metrics[0]:
            out[f"metric/{k}"] = max(out.get(f"metric/{k}", 0.0),
                                     _max_diff(metrics[0][k], metrics[1][k]))
    states = [dict(float_tensors(x.state_dict())) for x in learners]
    out["state"] = max((_max_diff(v, states[1][k]) for k, v in states[0].items()), default=0.0)
    return out

