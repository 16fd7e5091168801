"""Replay buffer (the paper's experience pool T, Algorithm 1).

Every tensor lives on the configured device from creation on. A whole batched env step
of ``n`` transitions goes in with one ``add`` (slice copies, no Python loop over
environments); ``sample`` draws indices uniformly with replacement from a seeded
``torch.Generator`` on the same device, so neither call synchronises with the host.

``next_obs`` is stored apart from ``obs`` on purpose: with same-step auto-reset the next
row's ``obs`` is the reset observation, while the TD target of a truncated transition
needs the true final observation (DESIGN.md §3 "The MDP").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from egac.generators import load_generator_state


@dataclass(frozen=True)
class Batch:
    """A sampled mini-batch; ``B`` is the batch size. All tensors are on the buffer's device.

    ``terminated`` is float32 (1.0 where the episode truly ended, 0.0 otherwise) so that it
    enters the TD target ``r + γ(1 − d)Q'`` without a cast. Truncation is not stored: a
    truncated transition bootstraps like any other.
    """

    obs: Tensor
    """``(B, obs_dim)`` float32, s_i."""
    action: Tensor
    """``(B, act_dim)`` float32, the executed action a_i."""
    reward: Tensor
    """``(B,)`` float32, r_{i+1}."""
    next_obs: Tensor
    """``(B, obs_dim)`` float32, s_{i+1} (the true final observation at episode ends)."""
    terminated: Tensor
    """``(B,)`` float32 in {0, 1}."""


_FLOAT_FIELDS = ("obs", "action", "reward", "next_obs")
FIELDS = (*_FLOAT_FIELDS, "terminated")
"""The storage tensors of a transition, in :class:`Batch` order."""


class ReplayBuffer:
    """Circular buffer of ``capacity`` transitions, preallocated on ``device``.

    Args:
        capacity: maximum number of stored transitions; the oldest are overwritten.
        obs_dim: observation size.
        act_dim: action size.
        device: where the storage and the sampling generator live.
        seed: seed of the sampling generator.

    Observations, actions and rewards are stored as float32 (any floating input dtype is
    accepted and cast), ``terminated`` as bool. ``size`` (a Python int, the number of
    stored transitions) and ``pos`` (the next row to write) are host-side counters, so
    reading them never synchronises with the device.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        device: torch.device | str = "cpu",
        seed: int = 0,
    ) -> None:
        for name, value in (("capacity", capacity), ("obs_dim", obs_dim), ("act_dim", act_dim)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: must be an int >= 1, got {value!r}")
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        f32 = torch.float32
        self.obs = torch.zeros(capacity, obs_dim, dtype=f32, device=device)
        self.action = torch.zeros(capacity, act_dim, dtype=f32, device=device)
        self.reward = torch.zeros(capacity, dtype=f32, device=device)
        self.next_obs = torch.zeros(capacity, obs_dim, dtype=f32, device=device)
        self.terminated = torch.zeros(capacity, dtype=torch.bool, device=device)
        # The storage's own device: "cuda" becomes "cuda:0", so device checks compare exactly.
        self.device = self.obs.device
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    @property
    def bytes_per_transition(self) -> int:
        """Storage bytes of one transition (4 · (2·obs_dim + act_dim + 1) + 1)."""
        return sum(getattr(self, k)[0].nbytes for k in FIELDS)

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated storage tensors (all ``capacity`` rows)."""
        return sum(getattr(self, k).nbytes for k in FIELDS)

    def _check(self, name: str, x: Tensor, shape: tuple[int, ...], floating: bool) -> None:
        if not isinstance(x, Tensor):
            raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
        if tuple(x.shape) != shape:
            want = "(" + ", ".join(["n", *map(str, shape[1:])]) + (",)" if len(shape) == 1 else ")")
            raise ValueError(f"{name}: expected shape {want} with n = {shape[0]}, "
                             f"got {tuple(x.shape)}")
        if floating and not x.is_floating_point():
            raise ValueError(f"{name}: expected a floating-point dtype, got {x.dtype}")
        if not floating and x.dtype != torch.bool:
            raise ValueError(f"{name}: expected dtype torch.bool, got {x.dtype}")
        if x.device != self.device:
            raise ValueError(f"{name}: expected device {self.device}, got {x.device}")

    @torch.no_grad()  # an input that requires grad must not pull the storage into a graph
    def add(
        self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor, terminated: Tensor
    ) -> None:
        """Insert one batched env step of ``n`` transitions (row ``k`` is env ``k``).

        Args:
            obs: ``(n, obs_dim)`` float.
            action: ``(n, act_dim)`` float, the executed action.
            reward: ``(n,)`` float.
            next_obs: ``(n, obs_dim)`` float (true final observation where an episode ended).
            terminated: ``(n,)`` bool, True where the episode ended by success (not truncation).

        Rows go to ``pos, pos+1, …`` modulo ``capacity``; when they run past the end, the
        rest wraps to row 0. ``n`` may not exceed ``capacity``.
        """
        if not isinstance(obs, Tensor) or obs.dim() != 2:
            shape = tuple(obs.shape) if isinstance(obs, Tensor) else type(obs).__name__
            raise ValueError(f"obs: expected shape (n, {self.obs_dim}), got {shape}")
        n = obs.shape[0]
        self._check("obs", obs, (n, self.obs_dim), True)
        self._check("action", action, (n, self.act_dim), True)
        self._check("reward", reward, (n,), True)
        self._check("next_obs", next_obs, (n, self.obs_dim), True)
        self._check("terminated", terminated, (n,), False)
        if n > self.capacity:
            raise ValueError(f"obs: batch of n = {n} transitions exceeds capacity {self.capacity}")
        first = min(n, self.capacity - self.pos)
        rest = n - first
        for name, x in zip(FIELDS, (obs, action, reward, next_obs, terminated), strict=True):
            store = getattr(self, name)
            store[self.pos : self.pos + first] = x[:first]
            if rest:
                store[:rest] = x[first:]
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """Draw ``batch_size`` stored transitions uniformly, with replacement.

        Only filled rows ``[0, size)`` can be drawn (the buffer fills from row 0 and stays
        full once it has wrapped). Raises ``ValueError`` on an empty buffer or when
        ``batch_size`` exceeds the stored count.
        """
        if self.size == 0:
            raise ValueError("batch_size: cannot sample from an empty replay buffer")
        if not 1 <= batch_size <= self.size:
            raise ValueError(f"batch_size: must be in [1, {self.size}] (the stored count), "
                             f"got {batch_size}")
        idx = torch.randint(
            0, self.size, (batch_size,), generator=self.generator, device=self.device
        )
        return Batch(
            obs=self.obs[idx],
            action=self.action[idx],
            reward=self.reward[idx],
            next_obs=self.next_obs[idx],
            terminated=self.terminated[idx].float(),
        )

    def state_dict(self, filled_only: bool = True) -> dict[str, Any]:
        """Everything needed to resume: storage, ``pos``, ``size`` and the generator state.

        With ``filled_only`` (default) only rows ``[0, size)`` are included (copied when the
        buffer is not yet full, since saving a slice would save its whole storage); else
        the full storage tensors are returned. Like ``nn.Module.state_dict``, returned
        tensors may share memory with the live buffer: serialise before adding more.
        """
        rows = self.size if filled_only else self.capacity
        sd: dict[str, Any] = {}
        for k in FIELDS:
            t = getattr(self, k)
            sd[k] = t if rows == self.capacity else t[:rows].clone()
        sd.update(
            capacity=self.capacity,
            pos=self.pos,
            size=self.size,
            generator=self.generator.get_state(),
        )
        return sd

    @torch.no_grad()
    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` (either form; tensors may be on any device)."""
        if sd["capacity"] != self.capacity:
            raise ValueError(f"capacity: checkpoint has {sd['capacity']}, buffer has "
                             f"{self.capacity}")
        size, pos = int(sd["size"]), int(sd["pos"])
        for k in FIELDS:
            src, store = sd[k], getattr(self, k)
            rows = src.shape[0]
            if rows not in (size, self.capacity) or src.shape[1:] != store.shape[1:]:
                raise ValueError(f"{k}: checkpoint shape {tuple(src.shape)} does not fit "
                                 f"buffer rows {tuple(store.shape[1:])} with size {size}")
            store[:rows].copy_(src)
        self.size, self.pos = size, pos
        load_generator_state(self.generator, sd["generator"], "replay buffer")
