"""What every learner offers the shared training loop (:mod:`egac.trainer`), and helpers.

The trainer owns the environments, the replay buffer and the global torch RNG (which
dropout draws from); a learner owns its networks, optimisers and its own device-side
``torch.Generator`` for exploration noise. One training step of the trainer reads::

    action = learner.act(obs, global_step)            # executed and stored in the buffer
    ... env step, buffer.add(obs, action, reward, next_obs, terminated) ...
    learner.on_episode_end(terminated | truncated)
    if buffer.size >= algo.learning_starts:          # act() is random before that
        metrics = learner.update(buffer.sample(algo.batch_size), global_step)

``global_step`` is the trainer's count of environment transitions collected so far.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol, TypeVar

import torch
from torch import Tensor, nn

from egac.buffer import Batch
from egac.checks import check

M = TypeVar("M", bound=nn.Module)


class Learner(Protocol):
    """The learner protocol. Learners subclass it explicitly to inherit the defaults."""

    def act(self, obs: Tensor, global_step: int, explore: bool = True) -> Tensor:
        """``obs (n, obs_dim) -> (n, act_dim)``: the action to execute and to store."""
        ...

    def on_episode_end(self, done: Tensor) -> None:
        """``done (n,)`` bool: envs whose episode just ended (terminated or truncated)."""
        return None

    def update(self, batch: Batch, global_step: int) -> dict[str, Tensor]:
        """One gradient step; detached 0-d metrics, e.g. ``critic_loss``, ``actor_loss``."""
        ...

    def act_metrics(self) -> dict[str, Tensor]:
        """Detached metrics of acting since the last call (none by default)."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        """Everything to resume: networks, targets, optimisers, generator state."""
        ...

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""
        ...


def check_widths(widths: Sequence[int], key: str, min_layers: int = 0) -> None:
    """Hidden-layer widths: at least ``min_layers`` positive ints."""
    check(
        len(widths) >= min_layers and all(isinstance(w, int) and w >= 1 for w in widths),
        key,
        f"must be a list of at least {min_layers} positive ints, got {list(widths)}",
    )


def validate_common(cfg: Any, prefix: str) -> None:
    """Checks shared by the off-policy actor-critic configs (DDPG, SAC, Eg-ac)."""
    for key in ("lr_actor", "lr_critic"):
        value = getattr(cfg, key)
        check(value > 0, f"{prefix}.{key}", f"must be > 0, got {value}")
    check(0 <= cfg.gamma <= 1, f"{prefix}.gamma", f"must be in [0, 1], got {cfg.gamma}")
    check(0 < cfg.tau <= 1, f"{prefix}.tau", f"must be in (0, 1], got {cfg.tau}")
    check(isinstance(cfg.batch_size, int) and cfg.batch_size >= 1, f"{prefix}.batch_size",
          f"must be an int >= 1, got {cfg.batch_size}")
    check(cfg.buffer_size >= cfg.batch_size, f"{prefix}.buffer_size",
          f"must be >= batch_size ({cfg.batch_size}), got {cfg.buffer_size}")
    check(cfg.learning_starts >= cfg.batch_size, f"{prefix}.learning_starts",
          f"must be >= batch_size ({cfg.batch_size}) so the first update finds a full batch, "
          f"got {cfg.learning_starts}")
    check(0 <= cfg.dropout < 1, f"{prefix}.dropout", f"must be in [0, 1), got {cfg.dropout}")
    check(cfg.q_bound is None or cfg.q_bound > 0, f"{prefix}.q_bound",
          f"must be > 0 or null, got {cfg.q_bound}")
    check_widths(cfg.critic_state_hidden, f"{prefix}.critic_state_hidden")
    check_widths(cfg.critic_action_hidden, f"{prefix}.critic_action_hidden")
    check_widths(cfg.critic_joint_hidden, f"{prefix}.critic_joint_hidden", min_layers=1)


@contextmanager
def seeded_init(seed: int) -> Iterator[None]:
    """Draw network initialisations from ``seed`` without touching the global RNG.

    Learners build their networks on the CPU inside this block and move them after, so
    the initial weights depend on ``seed`` alone: DDPG and Eg-ac runs with the same seed
    start from the same actor and critic, whatever the caller did with the global RNG.
    """
    with torch.random.fork_rng(devices=[]):
        torch.random.default_generator.manual_seed(seed)
        yield


def make_target(net: M) -> M:
    """A frozen copy θ' ← θ of ``net`` for TD targets: no gradients, always in eval mode."""
    target = copy.deepcopy(net)
    target.requires_grad_(False)
    target.eval()
    return target


@torch.no_grad()
def soft_update(target: Sequence[Tensor], online: Sequence[Tensor], tau: float) -> None:
    """Polyak update θ' ← τθ + (1 − τ)θ' in place, one fused call for all tensors.

    Eq. 10-11 (ζθ + (1 − ζ)θ' → θ'; the paper writes θ on the right, meaning the target).
    ζ there is this soft-update rate τ, not the optimiser's learning rate (DESIGN.md §4).
    ``lerp_(θ', θ, τ)`` computes θ' + τ(θ − θ') = τθ + (1 − τ)θ'. Pass parameter lists
    built once (``list(net.parameters())``), in matching order.
    """
    torch._foreach_lerp_(list(target), list(online), tau)
