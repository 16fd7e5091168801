# @package algo
# Jump-start RL (Uchendu et al. 2022): the encourager acts for the first h steps of each
# episode, the learner for the rest; h = h0·(stages − k)/stages shrinks a stage k when the
# moving average of training returns reaches the best seen. Keys (egac/algos/guided.py):
# algo.encourager.theta_e, algo.jsrl.h0, algo.jsrl.stages, algo.jsrl.window,
# algo.jsrl.tolerance, algo.hrlp.*
guide: jsrl
