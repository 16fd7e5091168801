"""Population training: K members of a sweep trained in one process (issue 12)."""
