# @package algo
# Eg-ac's guide (setting 10, Fig. 6): the executed action is the joint-space blend of the
# learner's and the encourager's (Eq. 4, Eq. 12), the actor loss goes through it, η = 0
# from algo.arc.cutoff_step on. +algo=egac is +algo=ddpg guide=arc.
# Keys (egac/algos/guide.py): algo.encourager.theta_e, algo.arc.eta_cap,
# algo.arc.cutoff_step, algo.arc.schedule (hard|linear), algo.hrlp.*
guide: arc
