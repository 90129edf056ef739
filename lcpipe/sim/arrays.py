"""Small array helpers for the simulator's hot path."""

from __future__ import annotations

import numpy as np


def clamp(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray) -> np.ndarray:
    """``np.clip`` without its per-call overhead (~10× cheaper on the small arrays of a step)."""
    return np.minimum(np.maximum(x, lo), hi)


def indices(mask: np.ndarray) -> np.ndarray:
    """Indices where a 1-d boolean mask is true: ``np.flatnonzero`` without its overhead (0.6
    instead of 3.0 µs per call, ``benchmarks/bench_ops.py``)."""
    return mask.nonzero()[0]
