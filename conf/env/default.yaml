# The ARA tracking MDP. Every key and its default lives in the schema,
# egac/sim/config.py `EnvConfig` (one source of truth); `--cfg job` prints them all.
# Override on the command line, e.g. env.num_envs=8 env.action_mode=acceleration.
num_envs: 1   # the paper steps one env
