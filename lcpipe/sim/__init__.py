"""The simulator stage: a vectorized highway (numpy only in the physics modules)."""
