"""The observation layout ``s = [p_a, ṗ_a, p_t]``, ``(n, 9)``, named in one place.

p_a: the end-effector position, ṗ_a its velocity, p_t the target position, each (n, 3) in
the drone's body frame (Section 2.3, DESIGN.md §3). Everything that reads a part of an
observation uses these slices or helpers, never literal indices.
"""

from __future__ import annotations

import torch
from torch import Tensor

ARM_POS = slice(0, 3)
"""p_a, the end-effector position [m]."""
ARM_VEL = slice(3, 6)
"""ṗ_a, the end-effector velocity [m/s]."""
TARGET_POS = slice(6, 9)
"""p_t, the target position [m]."""
OBS_DIM = 9


def observation(p_a: Tensor, v_a: Tensor, p_t: Tensor) -> Tensor:
    """s = [p_a, ṗ_a, p_t] ``(n, 9)`` from its parts, each ``(n, 3)``, in the slices' order."""
    return torch.cat((p_a, v_a, p_t), -1)


def arm_position(obs: Tensor) -> Tensor:
    """p_a, ``(..., 3)``."""
    return obs[..., ARM_POS]


def arm_velocity(obs: Tensor) -> Tensor:
    """ṗ_a, ``(..., 3)``."""
    return obs[..., ARM_VEL]


def target_position(obs: Tensor) -> Tensor:
    """p_t, ``(..., 3)``."""
    return obs[..., TARGET_POS]


def tracking_error(obs: Tensor) -> Tensor:
    """e = p_t − p_a, the error toward the target, ``(..., 3)``."""
    return obs[..., TARGET_POS] - obs[..., ARM_POS]
