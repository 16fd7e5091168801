"""One batched :class:`~egac.sim.env.ARAEnv` for K members of ``num_envs`` envs each.

Member k owns rows ``k·n .. (k+1)·n − 1`` (``n = env.num_envs``). Its envs carry its seed
and the local ids ``0 .. n−1``, so they draw exactly the resets a solo env seeded with
the member's seed draws (:func:`egac.sim.rng.uniform` is a pure function of seed, env id
and episode number): member k's episodes do not depend on K or on its neighbours.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from egac.config import Config
from egac.sim.env import ARAEnv


def make_population_env(cfgs: Sequence[Config], device: torch.device) -> ARAEnv:
    """The env of K members that share ``env``, ``target`` and ``disturbance`` and differ
    in ``seed``; the NaN guard is off, as the solo trainer's (:func:`egac.trainer.make_env`)."""
    cfg, k = cfgs[0], len(cfgs)
    n = cfg.env.num_envs
    env_cfg = dataclasses.replace(cfg.env, num_envs=k * n)
    seeds = [c.seed for c in cfgs for _ in range(n)]
    env = ARAEnv(env_cfg, cfg.target, cfg.disturbance, device=device, seed=cfg.seed,
                 seeds=seeds, env_ids=list(range(n)) * k)
    env.check_finite = False
    return env


def members(x: Tensor, k: int) -> Tensor:
    """``(K·n, ...) -> (K, n, ...)``: the env batch split by member (a view)."""
    return x.view(k, x.shape[0] // k, *x.shape[1:])


def member_env_state(env: ARAEnv, k: int, member: int, seed: int) -> dict[str, Any]:
    """Member ``member``'s rows of ``env.state_dict()`` in a solo env's format (``seed``,
    ``num_envs = n``), so that a solo run resumes from it."""
    sd = env.state_dict()
    n = env.num_envs // k
    out = {key: member_rows(sd[key], k, member) for key in ARAEnv._STATE}
    out.update(seed=seed, num_envs=n)
    return out


def load_member_env_states(env: ARAEnv, states: Sequence[dict[str, Any]]) -> None:
    """Restore every member's rows of ``env`` from its solo env state (a checkpoint's
    ``state["env"]``, as :func:`member_env_state` writes it), member k into rows
    ``k·n .. (k+1)·n − 1``."""
    k = len(states)
    n = env.num_envs // k
    for i, sd in enumerate(states):
        if int(sd["num_envs"]) != n:
            raise ValueError(f"env state of member {i} was saved with env.num_envs="
                             f"{sd['num_envs']}, this population has env.num_envs={n}")
    sd: dict[str, Any] = {}
    for key in ARAEnv._STATE:
        # Into a copy of the env's own tensor, so that its memory layout (the simulator's
        # (k, n) storage of (n, k) views) is the one that continues.
        whole = getattr(env, key).clone()
        for i, s in enumerate(states):
            members(whole, k)[i].copy_(s[key])
        sd[key] = whole
    sd.update(seed=env.seed, num_envs=env.num_envs)
    env.load_state_dict(sd)


def member_rows(x: Tensor, k: int, member: int) -> Tensor:
    """A copy of member ``member``'s rows of an env batch ``x (K·n, d)`` in the memory
    layout a solo env's tensor has: the simulator's step returns ``(n, d)`` views of
    ``(d, n)`` storage, and products on the other layout round differently, so a run
    resumed from a copy in another layout would drift from the uninterrupted one by
    rounding."""
    rows = members(x, k)[member]
    if x.dim() == 2 and x.stride(0) == 1 and x.shape[1] > 1:
        return rows.T.contiguous().T
    return rows.clone()


def join_members(xs: Sequence[Tensor]) -> Tensor:
    """The members' ``(n, d)`` rows as one env batch ``(K·n, d)`` in their own layout
    (the inverse of :func:`member_rows`)."""
    if xs[0].dim() == 2 and xs[0].stride(0) == 1 and xs[0].shape[1] > 1:
        return torch.cat([x.T for x in xs], dim=1).T
    return torch.cat(list(xs))
