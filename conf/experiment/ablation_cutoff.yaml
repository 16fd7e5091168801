# @package _global_
# Eg-ac ablation over the step at which the ARC hands over to the actor (setting 10: 3000),
# with the paper's hard switch and the linear decay.
#   python -m egac.train -m +algo=egac +experiment=ablation_cutoff hydra/launcher=local
hydra:
  sweeper:
    params:
      algo.arc.cutoff_step: 1000,3000,6000,12000
      algo.arc.schedule: hard,linear
      seed: range(5)
