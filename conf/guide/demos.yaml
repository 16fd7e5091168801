# @package algo
# Demonstrations in the buffer (as DDPGfD, Vecerik et al. 2017, without its extra losses):
# the encourager acts alone for the first algo.demos.steps transitions (default 3000, Eg-ac's
# guided phase), learning starts after them, then the learner acts alone.
# Keys (egac/algos/guided.py): algo.encourager.theta_e, algo.demos.steps, algo.hrlp.*
guide: demos
