"""Restoring a ``torch.Generator`` from a checkpoint written on another device type.

A CPU generator's state is 5 056 bytes (Mersenne Twister), a CUDA generator's 16 (Philox
seed and offset): one cannot be loaded into the other. A run moved between devices
(``resume=`` with another ``device``, ``egac.evaluate`` of a CUDA run on the CPU) therefore
reseeds the generator from the saved state's bytes — deterministically, so the same
checkpoint always continues the same way — and says that the random stream from here on is
not the one an unmoved run would have drawn.
"""

from __future__ import annotations

import hashlib
import logging

import torch
from torch import Tensor

log = logging.getLogger(__name__)


def load_generator_state(generator: torch.Generator, state: Tensor, what: str) -> None:
    """``generator.set_state(state)``, or, for a state of another device type, a seed derived
    from the state's bytes (with a warning naming ``what``)."""
    state = state.detach().cpu().to(torch.uint8)
    try:
        generator.set_state(state)
        return
    except RuntimeError:
        if state.numel() == generator.get_state().numel():
            raise  # the right size and still refused: a damaged state, not a device move
    seed = int.from_bytes(hashlib.sha256(state.numpy().tobytes()).digest()[:8], "little")
    generator.manual_seed(seed)
    log.warning("%s: the checkpoint's generator state was written on another device type "
                "(%d bytes, this %s generator's is %d); reseeded from it, so random draws "
                "from here on differ from those of a run that never moved", what,
                state.numel(), generator.device.type, generator.get_state().numel())
