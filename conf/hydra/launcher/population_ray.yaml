# A sweep as populations, each one Ray task (egac/population/submit.py; README "Population
# sweeps"): a local Ray cluster on this machine, or an existing cluster with
# hydra.launcher.ray.init.address=ray://HOST:10001 (pip install -e .[ray]).
#   python -m egac.train -m +algo=egac +experiment=ablation_eta_cap 'seed=range(10)' \
#       hydra/launcher=population_ray
defaults:
  - population

backend: ray
threads: 0              # each task's remote.num_cpus
ray:
  init:
    address: null         # null: a new local cluster (shut down when the sweep ends); auto, ray://HOST:10001
    num_cpus: null        # a new local cluster's cores (null: all); null with an address
    include_dashboard: false
  remote:
    num_cpus: 1           # each population's cores
    num_gpus: 0           # device=cuda: 1 (each population on its own GPU)
