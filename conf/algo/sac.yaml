# SAC (Haarnoja et al. 2018/2019): twin critics, squashed Gaussian, automatic entropy.
# Keys and defaults: egac/algos/sac.py `SACConfig`.
defaults:
  - /_schema_algo_sac@_here_
  - _self_

name: sac
