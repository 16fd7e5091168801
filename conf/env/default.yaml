# The ARA tracking MDP as the schema defines it: every key and its default lives in
# egac/sim/config.py `EnvConfig` (one source of truth), so this option sets only the kind
# it names; env=gym is the other choice. `--cfg job` prints the keys; override on the
# command line, e.g. env.num_envs=8 env.action_mode=acceleration.
kind: ara
