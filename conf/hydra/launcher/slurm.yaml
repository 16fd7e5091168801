# SLURM through Hydra's submitit launcher (pip install egac[launchers]); one CPU task per
# job, results land in the sweep dir as with the local launcher. Adjust partition/account.
#   python -m egac.train -m +experiment=compare_algos hydra/launcher=slurm \
#       hydra.launcher.partition=cpu
defaults:
  - submitit_slurm

timeout_min: 240
cpus_per_task: 2
mem_gb: 4
tasks_per_node: 1
nodes: 1
array_parallelism: 64
