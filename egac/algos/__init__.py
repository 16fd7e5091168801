"""Learners: one per file (DDPG, TD3, SAC; Eg-ac composes DDPG), all following :class:`Learner`."""

from egac.algos.base import Learner, OffPolicyConfig, OffPolicyLearner
from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.sac import SAC, SACConfig
from egac.algos.td3 import TD3, TD3Config

__all__ = ["DDPG", "SAC", "TD3", "DDPGConfig", "Learner", "OffPolicyConfig",
           "OffPolicyLearner", "SACConfig", "TD3Config"]
