# Parallel jobs on this machine through Hydra's joblib launcher (pip install egac[launchers]).
# One job per core: each job runs torch with `threads` (default 1) intra-op threads, so
# n_jobs × threads should not exceed the cores. -1 = all cores.
#   python -m egac.train -m +algo=egac +experiment=ablation_eta_cap hydra/launcher=local
defaults:
  - joblib

n_jobs: -1
# loky processes, not threads: each job has its own torch and RNG state.
backend: loky
