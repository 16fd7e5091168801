# Training: targets drift smoothly inside the workspace (DESIGN.md §3).
# Keys and defaults: egac/sim/config.py `TargetConfig`.
kind: drift
