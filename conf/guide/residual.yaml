# @package algo
# Residual policy learning (Silver et al. 2018; Johannink et al. 2019): executed action
# clip(a^E(s) + r(s)), r the learner's action with its output layer starting at zero; the
# buffer and critic see r. Keys (egac/algos/guided.py): algo.encourager.theta_e,
# algo.residual.random_warmup, algo.hrlp.*
guide: residual
