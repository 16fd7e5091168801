# Primary config of `python -m egac.evaluate` (tracking evaluation, Exp. 1-2, Fig. 12-20).
# The schema underneath is egac/evaluate.py `EvalConfig`. Each checkpoint's learner and arm
# (algo.*, env.*) come from the config stored in the checkpoint. Every key of the
# evaluation and its default lives in `EvalConfig` only (`--help` lists them); this file
# sets Hydra's run settings and ties the target and disturbance to `experiment_kind`.
#   python -m egac.evaluate checkpoints=multirun/2025-01-01/12-00-00          # Exp. 1
#   python -m egac.evaluate checkpoints=<run dir> experiment_kind=exp2        # Exp. 2
#   python -m egac.evaluate -m checkpoints=<sweep dir> experiment_kind=exp1,exp2
defaults:
  - evaluate_schema
  - _self_

# The evaluation's target and disturbance kinds follow the chosen experiment: this
# interpolation is why they are set here (the schemas' own defaults are the training ones).
# The path and sway parameters are the schemas' defaults (egac/sim/config.py); override any,
# e.g. target.speed=0.05 disturbance.amplitude=[0.02,0.02,0.01], or target.kind=static.
target:
  kind: ${experiments.${experiment_kind}.target}
disturbance:
  kind: ${experiments.${experiment_kind}.disturbance}

hydra:
  job_logging:
    handlers:
      console:
        stream: ext://sys.stderr
  job:
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
        exclude_keys: [checkpoints, labels, device, threads, out_dir, tensorboard]
  run:
    dir: outputs/eval/${now:%Y-%m-%d}/${now:%H-%M-%S.%f}
  sweep:
    dir: multirun/eval/${now:%Y-%m-%d}/${now:%H-%M-%S.%f}
    subdir: ${egac.run_dirname:${hydra.job.override_dirname}}
  help:
    app_name: egac.evaluate
    header: |
      ${hydra.help.app_name}: track the paper's floating targets with trained checkpoints.

      Usage:
        python -m egac.evaluate checkpoints=<file | run dir | sweep dir> [key=value ...]
        python -m egac.evaluate checkpoints=[<a>,<b>] experiment_kind=exp2 steps=400

      Writes <label>/trajectory.csv (time, end-effector and target position, error,
      velocities, action, act time per step), summary.csv (mean, steady-state and max
      error, act time) and eval/* TensorBoard scalars into the run directory or out_dir.
    footer: |
      Use --cfg job to print the composed config, --hydra-help for Hydra's own flags.
    template: |
      ${hydra.help.header}
      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
