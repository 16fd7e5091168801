# Exp. 2: a planar arc travelled back and forth, stationary base.
# Keys and defaults: egac/sim/config.py `TargetConfig` (center, path_radius, arc_angle, speed).
kind: planar_arc
