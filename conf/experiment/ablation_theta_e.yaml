# @package _global_
# Eg-ac ablation over the encourager gains θᴱ = [Kp, Kd] (setting 5: [0.5, 0.05]).
#   python -m egac.train -m +algo=egac +experiment=ablation_theta_e hydra/launcher=local
hydra:
  sweeper:
    params:
      algo.encourager.theta_e: "[0.25,0.05],[0.5,0.05],[1.0,0.05],[0.5,0.0],[0.5,0.2]"
      seed: range(5)
