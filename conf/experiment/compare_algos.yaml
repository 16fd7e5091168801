# @package _global_
# The paper's comparison (Fig. 7-11): DDPG, SAC and Eg-ac side by side at the paper's
# settings over 10 seeds.
#   python -m egac.train -m +experiment=compare_algos hydra/launcher=local
hydra:
  sweeper:
    params:
      +algo: ddpg,sac,egac
      seed: range(10)
