# Ray through Hydra's ray launcher (pip install egac[ray]): a local Ray cluster started on
# this machine, or an existing cluster with hydra.launcher.ray.init.address=ray://HOST:10001.
#   python -m egac.train -m +experiment=compare_algos hydra/launcher=ray_local
defaults:
  - ray

ray:
  init:
    num_cpus: null        # all cores of this machine
    include_dashboard: false
  remote:
    num_cpus: 1           # one core per job (threads=1)
