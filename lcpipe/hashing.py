"""Counter-based random numbers: uniforms from hashing integer keys (SplitMix64).

The simulator draws the random numbers of a vehicle from (seed, stream, world, vehicle id, step)
rather than from one shared generator, so a world's traffic depends only on its own history: two
runs with the same seed stay identical in every world until a policy makes that world differ (a
paired comparison), however the other worlds evolve.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser (Steele, Lea, Flood 2014) on a uint64 array, wrapping arithmetic."""
    z = np.asarray(x, dtype=np.uint64) + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def seed_state(seed: int) -> np.ndarray:
    """The hash state of a seed before any key: compute it once for many :func:`uniform_from`."""
    return splitmix64(np.atleast_1d(np.asarray(seed, dtype=np.uint64)))


def uniform_from(state: np.ndarray, *keys: np.ndarray | int) -> np.ndarray:
    """Uniforms in [0, 1) from a :func:`seed_state` and integer keys (broadcast together; each
    key is one SplitMix64 round, so pack small keys into one: ``(world << 32) | vehicle_id``)."""
    h = state
    for key in keys:
        h = splitmix64(h ^ np.asarray(key, dtype=np.int64).astype(np.uint64))
    return (h >> np.uint64(11)).astype(np.float64) * 2.0**-53


def hash_uniform(seed: int, *keys: np.ndarray | int) -> np.ndarray:
    """Uniforms in [0, 1) from a seed and integer keys (see :func:`uniform_from`)."""
    return uniform_from(seed_state(seed), *keys)
