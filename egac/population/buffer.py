"""K members' replay buffers in one set of tensors with a member axis.

Storage is ``(K, capacity, ...)``; one :meth:`StackedReplayBuffer.add` writes one batched
env step of every member, ``(K, n, ...)``, with slice copies. :meth:`~StackedReplayBuffer.sample`
draws member k's indices from member k's own generator, seeded as the solo trainer seeds
its buffer's (``derive_seed(seed, 1)``, egac/trainer.py), with the very call
:meth:`egac.buffer.ReplayBuffer.sample` makes: member k samples exactly what its solo
buffer samples. The draw is a Python loop over members (a generator is one stream); the
gather is one indexing op for all of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from egac.buffer import FIELDS, Batch
from egac.generators import load_generator_state


class StackedReplayBuffer:
    """Circular buffers of ``capacity`` transitions for K members, preallocated on ``device``.

    Args:
        capacity, obs_dim, act_dim, device: as :class:`egac.buffer.ReplayBuffer`.
        seeds: one sampling seed per member (K of them).

    Every member adds the same number of rows at each step, so ``pos`` and ``size`` are
    shared host-side counters.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int,
                 device: torch.device | str, seeds: Sequence[int]) -> None:
        k = len(seeds)
        if k < 1:
            raise ValueError("seeds: a population needs at least one member")
        self.k, self.capacity, self.obs_dim, self.act_dim = k, capacity, obs_dim, act_dim
        f32 = torch.float32
        self.obs = torch.zeros(k, capacity, obs_dim, dtype=f32, device=device)
        self.action = torch.zeros(k, capacity, act_dim, dtype=f32, device=device)
        self.reward = torch.zeros(k, capacity, dtype=f32, device=device)
        self.next_obs = torch.zeros(k, capacity, obs_dim, dtype=f32, device=device)
        self.terminated = torch.zeros(k, capacity, dtype=torch.bool, device=device)
        self.device = self.obs.device
        self.generators = [torch.Generator(device=self.device) for _ in seeds]
        for g, s in zip(self.generators, seeds, strict=True):
            g.manual_seed(s)
        self._members = torch.arange(k, device=self.device).unsqueeze(-1)
        self.pos = 0
        self.size = 0

    @torch.no_grad()
    def add(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor,
            terminated: Tensor) -> None:
        """Insert one batched env step of every member: ``obs``, ``next_obs``
        ``(K, n, obs_dim)``, ``action`` ``(K, n, act_dim)``, ``reward`` ``(K, n)`` float,
        ``terminated`` ``(K, n)`` bool; row ``i`` of member k is its env ``i``, written
        where :meth:`egac.buffer.ReplayBuffer.add` writes it."""
        if obs.dim() != 3 or obs.shape[0] != self.k:
            raise ValueError(f"obs: expected shape ({self.k}, n, {self.obs_dim}), got "
                             f"{tuple(obs.shape)}")
        n = obs.shape[1]
        if n > self.capacity:
            raise ValueError(f"obs: batch of n = {n} transitions exceeds capacity {self.capacity}")
        first = min(n, self.capacity - self.pos)
        rest = n - first
        for name, x in zip(FIELDS, (obs, action, reward, next_obs, terminated), strict=True):
            store = getattr(self, name)
            store[:, self.pos : self.pos + first] = x[:, :first]
            if rest:
                store[:, :rest] = x[:, first:]
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, active: Sequence[bool] | None = None) -> Batch:
        """Each member's ``batch_size`` transitions, uniformly with replacement from its own
        rows; every field gets a leading member axis (``obs`` ``(K, B, obs_dim)``, ...).

        Members not ``active`` (``None``: all are) draw nothing — a solo buffer is not
        sampled before its run's updates begin — and get row 0 ``batch_size`` times, which
        an update that leaves them untouched never reads into anything kept."""
        if not 1 <= batch_size <= self.size:
            raise ValueError(f"batch_size: must be in [1, {self.size}] (the stored count), "
                             f"got {batch_size}")
        idx = torch.stack([
            torch.randint(0, self.size, (batch_size,), generator=g, device=self.device)
            if active is None or active[k]
            else torch.zeros(batch_size, dtype=torch.long, device=self.device)
            for k, g in enumerate(self.generators)])
        at = (self._members, idx)
        return Batch(obs=self.obs[at], action=self.action[at], reward=self.reward[at],
                     next_obs=self.next_obs[at], terminated=self.terminated[at].float())

    def load_member_state_dict(self, member: int, sd: dict[str, Any]) -> None:
        """Restore member ``member``'s rows and generator from a solo buffer's state dict
        (:meth:`egac.buffer.ReplayBuffer.state_dict`). All members share ``pos`` and
        ``size``: a state that disagrees with the members already loaded is refused."""
        if int(sd["capacity"]) != self.capacity:
            raise ValueError(f"buffer state has capacity {sd['capacity']}, this buffer "
                             f"{self.capacity} (algo.buffer_size)")
        pos, size = int(sd["pos"]), int(sd["size"])
        if member and (pos, size) != (self.pos, self.size):
            raise ValueError(f"buffer state of member {member} is at pos {pos}, size {size}; "
                             f"the others at pos {self.pos}, size {self.size}")
        for name in FIELDS:
            rows, store = sd[name], getattr(self, name)
            if rows.shape[0] not in (size, self.capacity) or rows.shape[1:] != store.shape[2:]:
                raise ValueError(f"{name}: state shape {tuple(rows.shape)} does not fit "
                                 f"buffer rows {tuple(store.shape[2:])} with size {size}")
            store[member, : rows.shape[0]] = rows.to(self.device)
        self.pos, self.size = pos, size
        load_generator_state(self.generators[member], sd["generator"],
                             f"replay buffer of member {member}")

    def member_state_dict(self, member: int) -> dict[str, Any]:
        """Member ``member``'s buffer in :meth:`egac.buffer.ReplayBuffer.state_dict`'s format
        (filled rows only), so that a solo run resumes with it."""
        sd: dict[str, Any] = {name: getattr(self, name)[member, : self.size].clone()
                              for name in FIELDS}
        sd.update(capacity=self.capacity, pos=self.pos, size=self.size,
                  generator=self.generators[member].get_state())
        return sd
