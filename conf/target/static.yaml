# A fixed target per episode (plain reaching; for checks and debugging).
kind: static
