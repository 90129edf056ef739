"""Experience replay (Lin 1992; the paper's ref. [21]): a fixed-capacity ring of transitions.

Transitions are stored in one preallocated float32 numpy array, a row per transition (obs |
next_obs | action | reward | terminated | truncated), and sampled uniformly with a seeded
``numpy.random.Generator``: one gather per minibatch, whose columns come back as numpy views (the
update, :mod:`lcpipe.rl.gradients`, is numpy arithmetic).
``add`` takes a batch of transitions (one simulator step of many agents), ``extend`` a whole
dataset as arrays (the offline loader's output). ``terminated`` and ``truncated`` are kept apart:
truncation is not termination.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from lcpipe.errors import DataFormatError

#: Keys ``extend`` needs; extra keys (``episode_id``, reward components, ...) are ignored.
TRANSITION_KEYS: tuple[str, ...] = (
    "obs",
    "action",
    "reward",
    "next_obs",
    "terminated",
    "truncated",
)


@dataclass(frozen=True)
class Batch:
    """A sampled minibatch; every field is a float32 array, flags are 0.0/1.0."""

    obs: np.ndarray  # (b, d)
    action: np.ndarray  # (b,) [rad/s^2]
    reward: np.ndarray  # (b,)
    next_obs: np.ndarray  # (b, d)
    terminated: np.ndarray  # (b,)
    truncated: np.ndarray  # (b,)


class ReplayBuffer:
    """Fixed-capacity ring buffer of transitions with uniform sampling."""

    def __init__(self, capacity: int, obs_dim: int, seed: int = 0) -> None:
        if capacity < 1 or obs_dim < 1:
            raise ValueError(f"capacity and obs_dim must be >= 1, got {capacity}, {obs_dim}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.rng = np.random.default_rng(seed)
        d = obs_dim
        self._cols = {
            "obs": slice(0, d),
            "next_obs": slice(d, 2 * d),
            "action": 2 * d,
            "reward": 2 * d + 1,
            "terminated": 2 * d + 2,
            "truncated": 2 * d + 3,
        }
        self._data = np.zeros((capacity, 2 * d + 4), np.float32)
        self._pos = 0  # next write position
        self._size = 0
        self.added = 0  # transitions ever added

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> None:
        """Append a batch of n transitions (obs (n, d), the rest (n,)); old ones are overwritten."""
        self.extend(
            {
                "obs": obs,
                "action": action,
                "reward": reward,
                "next_obs": next_obs,
                "terminated": terminated,
                "truncated": truncated,
            }
        )

    def extend(self, arrays: Mapping[str, Any]) -> None:
        """Append every transition of ``arrays`` (keys :data:`TRANSITION_KEYS`), validated."""
        cols = validate_transitions(arrays, self.obs_dim)
        n = len(cols["action"])
        if n == 0:
            return
        if n > self.capacity:  # only the newest `capacity` survive
            cols = {k: v[n - self.capacity :] for k, v in cols.items()}
            self._pos = (self._pos + n - self.capacity) % self.capacity
            self.added += n - self.capacity
            n = self.capacity
        idx = (self._pos + np.arange(n)) % self.capacity
        for key, col in self._cols.items():
            self._data[idx, col] = cols[key]
        self._pos = int((self._pos + n) % self.capacity)
        self._size = min(self._size + n, self.capacity)
        self.added += n

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self._size, batch_size)
        rows = self._data[idx]
        c = self._cols
        return Batch(
            obs=rows[:, c["obs"]],
            action=rows[:, c["action"]],
            reward=rows[:, c["reward"]],
            next_obs=rows[:, c["next_obs"]],
            terminated=rows[:, c["terminated"]],
            truncated=rows[:, c["truncated"]],
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """Live views of the stored transitions (storage order, not insertion order)."""
        return {key: self._data[: self._size, col] for key, col in self._cols.items()}

    def obs_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std of the stored observations, per dimension (float32; zeros/ones if empty)."""
        if self._size == 0:
            return np.zeros(self.obs_dim, np.float32), np.ones(self.obs_dim, np.float32)
        obs = self._data[: self._size, self._cols["obs"]].astype(np.float64)
        return obs.mean(axis=0).astype(np.float32), obs.std(axis=0).astype(np.float32)


def validate_transitions(arrays: Mapping[str, Any], obs_dim: int) -> dict[str, np.ndarray]:
    """Check keys, shapes and finiteness; return the arrays of :data:`TRANSITION_KEYS`."""
    missing = [k for k in TRANSITION_KEYS if k not in arrays]
    if missing:
        raise DataFormatError(f"transitions: missing arrays {missing} (have {sorted(arrays)})")
    cols = {k: np.asarray(arrays[k]) for k in TRANSITION_KEYS}
    n = cols["obs"].shape[0] if cols["obs"].ndim == 2 else -1
    for k in ("obs", "next_obs"):
        if cols[k].shape != (n, obs_dim):
            raise DataFormatError(
                f"transitions: {k} has shape {cols[k].shape}, expected ({n}, {obs_dim})"
            )
    for k in ("action", "reward", "terminated", "truncated"):
        if cols[k].shape != (n,):
            raise DataFormatError(f"transitions: {k} has shape {cols[k].shape}, expected ({n},)")
    for k in ("obs", "action", "reward", "next_obs"):
        bad = ~np.isfinite(cols[k].reshape(n, -1)).all(axis=1)
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise DataFormatError(
                f"transitions: {k} has {int(bad.sum())} non-finite rows (first at row {first})"
            )
    return cols
