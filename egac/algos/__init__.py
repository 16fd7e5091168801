"""Learners: one per file (DDPG, TD3, SAC; Eg-ac composes DDPG with the arc guide), all
following :class:`Learner`; :class:`Guided` composes any of them with a guide
(egac/algos/guided.py)."""

from egac.algos.base import Learner, OffPolicyConfig, OffPolicyLearner
from egac.algos.ddpg import DDPG, DDPGConfig
from egac.algos.guided import GuideConfig, Guided
from egac.algos.sac import SAC, SACConfig
from egac.algos.td3 import TD3, TD3Config

__all__ = ["DDPG", "SAC", "TD3", "DDPGConfig", "GuideConfig", "Guided", "Learner",
           "OffPolicyConfig", "OffPolicyLearner", "SACConfig", "TD3Config"]
