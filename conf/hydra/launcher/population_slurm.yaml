# A sweep as populations, each one SLURM job (egac/population/submit.py; README "Population
# sweeps"): the jobs that can share a computation train as one population of up to
# max_members on one node; the others run solo, one job each. Set the partition/account:
#   python -m egac.train -m +algo=egac +experiment=ablation_eta_cap 'seed=range(10)' \
#       hydra/launcher=population_slurm hydra.launcher.submitit.slurm_partition=gpu \
#       hydra.launcher.submitit.gpus_per_node=1 device=cuda
# Any parameter of submitit's AutoExecutor.update_parameters goes under submitit
# (+hydra.launcher.submitit.slurm_qos=high for one not listed here).
defaults:
  - population

backend: submitit
threads: 0              # the job's cpus_per_task ($SLURM_CPUS_PER_TASK)
submitit:
  cluster: slurm
  folder: ${hydra.sweep.dir}/.submitit/%j
  timeout_min: 480        # SLURM stops a job after this; re-running the sweep resumes it
  cpus_per_task: 2
  gpus_per_node: 0        # device=cuda: 1 (each population on its own GPU)
  mem_gb: 16
  nodes: 1
  tasks_per_node: 1
  slurm_partition: null
  slurm_account: null
  slurm_array_parallelism: 64
