"""Counter-based random numbers for the simulator.

A reset draws its random numbers as a pure function of ``(seed, env index, episode
number, draw index)`` through an integer hash, instead of from a stateful generator. That
keeps the env step a pure function of tensors (``torch.compile`` fuses it whole, resets
included), makes every env's episode sequence independent of how many envs run beside it,
and leaves nothing to checkpoint but the per-env episode counters.

The hash is the 32-bit integer mixer of degski/Wellons (two multiply-xorshift rounds) on
int64 tensors with every product kept below 2⁶³, so it is exact on any device.
"""

from __future__ import annotations

import torch
from torch import Tensor

_M32 = 0xFFFFFFFF
_MUL = 0x45D9F3B


def mix32(x: Tensor) -> Tensor:
    """Bijective 32-bit mixer on int64 tensors holding values in [0, 2³²)."""
    x = ((x >> 16) ^ x) * _MUL & _M32
    x = ((x >> 16) ^ x) * _MUL & _M32
    return (x >> 16) ^ x


def uniform(seed: int | Tensor, env_ids: Tensor, episode: Tensor, k: int,
            dtype=torch.float32) -> Tensor:
    """``k`` uniforms in [0, 1) per env, ``(n, k)``.

    ``env_ids`` and ``episode`` are int64 ``(n,)``; ``seed`` any Python int, or an int64
    ``(n,)`` tensor of per-env seeds (the hash is elementwise, so env ``i`` then draws what
    a Python-int ``seed[i]`` would give it).
    """
    draw = torch.arange(k, device=env_ids.device, dtype=torch.int64)
    base = mix32((env_ids * 0x9E3779B1 + (seed & _M32)) & _M32)
    base = mix32((base ^ (episode & _M32)) * 0x2545F49 & _M32)
    x = mix32((base.unsqueeze(-1) + draw * 0x6C8E9CF5) & _M32)
    return (x >> 8).to(dtype) * (1.0 / (1 << 24))
