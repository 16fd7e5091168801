"""DDPG (Lillicrap et al. 2015): the paper's Algorithm 1 without the ARC guide.

In: batched observations to act on, and replay mini-batches to learn from. Out: the
actions to execute, and detached loss metrics ``critic_loss``, ``actor_loss``.

DDPG is TD3 (``egac/algos/td3.py``) with one critic, no target policy smoothing and an
actor step at every update, as Stable-Baselines3 writes it: the losses (Eq. 6-9), the
Polyak step (Eq. 10-11) and the one update live there.

Eg-ac composes this class rather than copying it (``egac/algos/egac.py``):

- acting: :meth:`DDPG.actor_action` gives the actor's noisy action μ(s) + g(t) alone, which
  Eg-ac blends with its encourager before execution;
- learning: an :class:`~egac.algos.td3.ActionTransform`, when set, maps μ(s) inside
  :func:`~egac.algos.td3.compute_loss_pi`, so the actor loss (Eq. 8-9) differentiates
  through the blend.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from egac.algos.td3 import TD3, DeterministicConfig, Variant


@dataclass
class DDPGConfig(DeterministicConfig):
    """DDPG hyper-parameters (Hydra group ``algo``).

    Defaults are the paper's settings 4, 6, 7 except ``dropout`` (0, not 0.5); the paper
    gives no warm-up (``learning_starts``) or input scale (``obs_scale``). Each says why.
    """


class DDPG(TD3):
    """DDPG learner: deterministic actor μ, critic Q, their targets μ', Q', and Adam.

    Args: as :class:`~egac.algos.td3.TD3` (``cfg`` a :class:`DDPGConfig`).
    """

    NAME = "DDPG"

    @staticmethod
    def default_config() -> DDPGConfig:
        return DDPGConfig()

    @staticmethod
    def variant_of(cfg: Any) -> Variant:
        return Variant(n_critics=1, policy_delay=1, target_policy_noise=0.0,
                       target_noise_clip=0.0)
