# Primary config of `python -m egac.train`. The schema underneath is egac/config.py
# (`config_schema`): a wrong type, an unknown key or an out-of-range value stops the run
# before training, naming the key.
#
# `algo` is on purpose not in this defaults list: choose it with +algo=<name>
# (ddpg, sac, egac); a run without one stops with the list of choices.
defaults:
  - config_schema
  - env: default
  - target: drift
  - disturbance: none
  - override hydra/help: egac
  - _self_

seed: 0
device: auto        # auto | cpu | cuda | cuda:<index>
threads: 1          # torch intra-op threads (small nets); 0: $OMP_NUM_THREADS, else all cores
resume: null        # a checkpoint file, or a run dir / its checkpoints/ (latest step)

train:
  total_steps: 20000      # N, setting 3
  updates_per_step: 1.0   # UTD ratio; warm-up is algo.learning_starts
  log_interval: 200
  stats_window: 100
  checkpoint_interval: 5000
  save_buffer: false      # true for an exact resume (the buffer is most of the state)
  progress_bar: true

hydra:
  job_logging:
    handlers:
      console:
        stream: ext://sys.stderr   # logs and errors on stderr, like the progress bar
  job:
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
        # Keys that do not change the results stay out of sweep directory names.
        exclude_keys: [device, threads, resume, train.progress_bar, train.log_interval]
  # Microseconds in the names: runs started in the same second (a shell loop, a job array)
  # must not share a directory, where Hydra would overwrite each other's .hydra/ records.
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S.%f}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S.%f}
    # One run = one directory named from its overrides, e.g. `algo.arc.eta_cap=0.1,seed=3`,
    # so TensorBoard run names read as the sweep's settings.
    subdir: ${hydra.job.override_dirname}
