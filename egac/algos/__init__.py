"""Learners: one per file (DDPG, SAC; Eg-ac composes DDPG), all following :class:`Learner`."""

from egac.algos.base import Learner
from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.sac import SAC, SACConfig

__all__ = ["DDPG", "SAC", "DDPGConfig", "Learner", "SACConfig"]
