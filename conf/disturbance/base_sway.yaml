# Exp. 1: the drone body sways under wind. Keys and defaults (amplitude, frequency):
# egac/sim/config.py `DisturbanceConfig`.
kind: base_sway
