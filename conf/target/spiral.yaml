# Exp. 1: a spatial spiral (the paper pairs it with disturbance=base_sway).
# Keys and defaults: egac/sim/config.py `TargetConfig` (center, path_radius, pitch, speed).
kind: spiral
