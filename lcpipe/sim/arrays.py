"""Small array helpers for the simulator's hot path."""

from __future__ import annotations

import numpy as np


def clamp(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray) -> np.ndarray:
    """``np.clip`` without its per-call overhead (~10× cheaper on the small arrays of a step)."""
    return np.minimum(np.maximum(x, lo), hi)
