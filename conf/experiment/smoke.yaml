# @package _global_
# Tiny budgets and networks: checks that a pipeline (sweep, launcher, notebook) runs end to
# end in seconds. Numbers from it mean nothing.
#   python -m egac.train +algo=egac +experiment=smoke
# Put +experiment after +algo: appended groups compose in command-line order, and the
# later one wins.
train:
  total_steps: 200
  log_interval: 50
  checkpoint_interval: 0
  progress_bar: false
env:
  # Episodes end within the run (episodes.csv and rollout/* get rows), and the final
  # evaluation's rollouts last 64 steps instead of 256.
  max_episode_steps: 64
algo:
  compile: false  # compiling takes longer than these runs
  learning_starts: 100
  actor_hidden: [16, 16, 16]
  critic_state_hidden: [16, 16]
  critic_action_hidden: [16, 16]
  critic_joint_hidden: [16]
