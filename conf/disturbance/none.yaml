# Stationary base.
kind: none
