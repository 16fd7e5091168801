# TD3 (Fujimoto et al. 2018): DDPG with twin critics, target policy smoothing and delayed
# actor/target updates. Keys and defaults: egac/algos/td3.py `TD3Config` (DDPG's keys plus
# policy_delay, target_policy_noise, target_noise_clip).
defaults:
  - /_schema_algo_td3@_here_
  - _self_

name: td3
