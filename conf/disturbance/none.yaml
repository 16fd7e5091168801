# Stationary base.
# The option's own kind (not a restated default; see conf/config.yaml).
kind: none
