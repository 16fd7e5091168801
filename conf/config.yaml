# Primary config of `python -m egac.train`. The schema underneath is egac/config.py
# (`config_schema`): a wrong type, an unknown key or an out-of-range value stops the run
# before training, naming the key.
#
# Every key's default lives in the dataclasses only (egac/config.py `Config`,
# `TrainConfig`; egac/sim/config.py), so this file holds no values: it picks the groups
# and sets Hydra's own run settings. `--help` and `--cfg job` print every key with its
# default; tests/test_config.py checks that the composed defaults are the dataclasses'.
# A group option sets only what makes it that option: target/<kind>.yaml and
# disturbance/<kind>.yaml set `kind`, even where it equals the schema default, so that
# `target=drift` means drift whatever `TargetConfig.kind` defaults to.
#
# `algo` is on purpose not in this defaults list: choose it with +algo=<name>
# (ddpg, td3, sac, egac); a run without one stops with the list of choices.
defaults:
  - config_schema
  - env: default
  - target: drift
  - disturbance: none
  # guide=<name> (none, arc, residual, jsrl, demos) writes algo.guide; null: the learner's
  # own (none, or arc for +algo=egac). It must come before the appended +algo (egac/config.py).
  - guide: null
  - override hydra/help: egac
  - _self_

hydra:
  # egac writes .hydra/ itself once a run is accepted (egac/train.py `write_record`):
  # Hydra's own writing comes before any check, so a refused resume overwrote the record
  # of the run it was refused for.
  output_subdir: null
  callbacks:
    # An unwritable hydra.run.dir: one line before Hydra's log file fails with a traceback.
    run_dir_check:
      _target_: egac.train.RunDirCheck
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
    # so TensorBoard run names read as the sweep's settings; a name past the file system's
    # 255 bytes is cut and ends in a hash of the whole name (egac/run_names.py).
    subdir: ${egac.run_dirname:${hydra.job.override_dirname}}
