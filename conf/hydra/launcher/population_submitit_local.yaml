# Populations as submitit jobs on this machine: the code path of population_slurm, without
# a cluster (each population, and each solo job, one process that submitit starts; all start
# at once). python -m egac.train -m +algo=egac 'seed=range(8)' \
#     hydra/launcher=population_submitit_local hydra.launcher.max_members=4
defaults:
  - population

backend: submitit
threads: 1
submitit:
  cluster: local
  folder: ${hydra.sweep.dir}/.submitit/%j
  timeout_min: 1440        # submitit stops a job after this; a re-run resumes it
  cpus_per_task: 1
  gpus_per_node: 0        # device=cuda: 1 (submitit hides the GPUs from a job without)
