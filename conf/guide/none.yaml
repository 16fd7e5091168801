# @package algo
# No guide: the learner alone (the default of +algo=ddpg|td3|sac). Every guide key under
# algo. keeps its default; setting one is an error that names the guide reading it.
guide: none
