# DDPG (Lillicrap et al. 2015), the paper's Algorithm 1 without the ARC guide.
# Keys, defaults (the paper's settings 4, 6, 7) and their meaning: egac/algos/ddpg.py
# `DDPGConfig`. Override e.g. algo.lr_actor=3e-4 algo.dropout=0.
defaults:
  - /_schema_algo_ddpg@_here_
  - _self_

name: ddpg
