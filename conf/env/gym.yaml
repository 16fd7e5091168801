# Any gymnasium env with a Box action space, by its id (egac/gym_vector.py):
#   python -m egac.train +algo=td3 env=gym env.id=Pendulum-v1 env.num_envs=4
# env.id defaults to Pendulum-v1 (egac/sim/config.py `EnvConfig`, like every default); the
# ARA's other env keys and the target and disturbance groups do not apply. The learners'
# defaults are the ARA's scales: set algo.obs_scale, algo.noise_scale and algo.q_bound for
# the env (README "Other gymnasium envs"; benchmarks/yardstick.py for Pendulum-v1).
# Eg-ac's guide is the ARA's and refuses this option.
kind: gym
