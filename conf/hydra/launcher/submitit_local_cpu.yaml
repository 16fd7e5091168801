# submitit's local executor (same code path as SLURM, on this machine): a dry run of a SLURM
# sweep. python -m egac.train -m +algo=egac hydra/launcher=submitit_local_cpu ...
defaults:
  - submitit_local

timeout_min: 60
cpus_per_task: 1
gpus_per_node: 0
