# The ARA tracking MDP as the schema defines it: every key and its default lives in
# egac/sim/config.py `EnvConfig` (one source of truth), so this option sets nothing; it
# is the `env` group's one choice, the place a named arm or MDP variant would go beside.
# `--cfg job` prints the keys; override on the command line, e.g. env.num_envs=8
# env.action_mode=acceleration.
