# Training: targets drift smoothly inside the workspace (DESIGN.md §3).
# Keys and defaults: egac/sim/config.py `TargetConfig`.
# The option's own kind (not a restated default; see conf/config.yaml).
kind: drift
