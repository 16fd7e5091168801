# @package _global_
# Eg-ac ablation over the ARC's adoption-rate cap (setting 10: 0.3; 0 is plain DDPG).
#   python -m egac.train -m +algo=egac +experiment=ablation_eta_cap hydra/launcher=local
hydra:
  sweeper:
    params:
      algo.arc.eta_cap: 0.0,0.1,0.2,0.3,0.5
      seed: range(5)
