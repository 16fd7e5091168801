# Eg-ac (the paper's Algorithm 1): DDPG + encourager (Eq. 12) blended in joint space by the
# ARC (setting 10), with an optional HRLP reward transform. Keys and defaults:
# egac/algos/egac.py `EgACConfig` (DDPG's keys) and egac/algos/guide.py (the guide's).
# Ablate e.g. algo.encourager.theta_e=[1.0,0.05] algo.arc.eta_cap=0.1 algo.arc.cutoff_step=6000
defaults:
  - /_schema_algo_egac@_here_
  - _self_

name: egac
