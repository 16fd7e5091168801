# Primary config of `python -m egac.evaluate` (tracking evaluation, Exp. 1-2, Fig. 12-20).
# The schema underneath is egac/evaluate.py `EvalConfig`. Each checkpoint's learner and arm
# (algo.*, env.*) come from the config stored in the checkpoint; this file sets only what
# the evaluation itself chooses.
#   python -m egac.evaluate checkpoints=multirun/2025-01-01/12-00-00          # Exp. 1
#   python -m egac.evaluate checkpoints=<run dir> experiment_kind=exp2        # Exp. 2
#   python -m egac.evaluate -m checkpoints=<sweep dir> experiment_kind=exp1,exp2
defaults:
  - evaluate_schema
  - _self_

checkpoints: ???          # checkpoint files, run dirs (latest step) or a sweep dir: a path or [a,b]
labels: null              # one name per checkpoint found; null: the algo (+ what differs)
experiment_kind: exp1     # a key of `experiments`
experiments:
  exp1: {target: spiral, disturbance: base_sway}     # Fig. 12-15: spiral, wind sway
  exp2: {target: planar_arc, disturbance: none}      # Fig. 16-19: planar arc, still base
# The path and sway parameters are the schemas' defaults (egac/sim/config.py); override any,
# e.g. target.speed=0.05 disturbance.amplitude=[0.02,0.02,0.01], or target.kind=static.
target:
  kind: ${experiments.${experiment_kind}.target}
disturbance:
  kind: ${experiments.${experiment_kind}.disturbance}
steps: null               # control steps; null: `seconds`, else the whole trajectory
seconds: null             # (three spiral turns, 37.7 s; one arc sweep there and back, 19.7 s)
seed: 0                   # the arm's start and the sway phases, the same for every checkpoint
steady_state_fraction: 0.5
warmup_acts: 10
device: cpu               # cpu | auto | cuda | cuda:<index>
threads: 1
tensorboard: true
out_dir: null             # null: Hydra's run dir below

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
    subdir: ${hydra.job.override_dirname}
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
