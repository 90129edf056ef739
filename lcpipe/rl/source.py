"""Where transitions come from: the one thing that differs between online and offline training.

The trainer (:func:`lcpipe.rl.trainer.train`) runs one loop; a :class:`TransitionSource` feeds its
replay buffer:

* **offline** (:class:`ArraySource`): a fixed dataset handed over as arrays by the replay loader;
  ``fill`` puts all of it into the buffer, ``step`` adds nothing.
* **online** (simulator in the loop, in ``lcpipe.sim``): ``fill`` runs the warm-up, ``step``
  advances the simulator by one step of dt, acting with the exploration policy it is given
  (``policy.act(obs) -> yaw accelerations``), adds the resulting transitions and returns the
  episodes (lane changes) that ended, which the trainer logs.

``on_update(step)`` is called after every gradient update (a hook for schedules, logging,
curricula); ``dataset_ids`` are recorded in every checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from lcpipe.errors import ConfigError
from lcpipe.rl.replay import ReplayBuffer, validate_transitions


@runtime_checkable
class Policy(Protocol):
    """Anything that maps a batch of observations (n, d) to yaw accelerations (n,) [rad/s^2]."""

    def act(self, obs: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished lane change reported by a source (paper eq. 6: R = R_acce + R_rate + R_time)."""

    total_reward: float
    reward_acce: float
    reward_rate: float
    reward_time: float
    outcome: str  # e.g. "completed", "truncated", "aborted", "collision"
    length_steps: int = 0
    extra: Mapping[str, Any] = field(default_factory=dict)


@runtime_checkable
class TransitionSource(Protocol):
    """The data side of training; see the module docstring."""

    obs_dim: int
    dataset_ids: tuple[str, ...]

    def fill(self, buffer: ReplayBuffer, n_steps: int) -> None:
        """Put the first transitions into ``buffer`` (offline: all; online: ``n_steps`` warm-up)."""
        ...

    def step(self, buffer: ReplayBuffer, policy: Policy) -> Sequence[EpisodeRecord]:
        """One training step's new data (online: one simulator step with ``policy``)."""
        ...

    def on_update(self, step: int) -> None:
        """Called after gradient update number ``step`` (1-based)."""
        ...


class ArraySource:
    """Offline source: a fixed dataset of transitions held as arrays.

    ``arrays`` has the keys of :data:`lcpipe.rl.replay.TRANSITION_KEYS` (``obs`` (n, d) float32,
    ``action``, ``reward``, ``next_obs``, ``terminated``, ``truncated``) and usually ``episode_id``.
    """

    def __init__(self, arrays: Mapping[str, np.ndarray], dataset_ids: Sequence[str] = ()) -> None:
        obs = np.asarray(arrays["obs"]) if "obs" in arrays else None
        if obs is None or obs.ndim != 2:
            raise ConfigError("offline source: arrays need an 'obs' array of shape (n, d)")
        self.obs_dim = int(obs.shape[1])
        self.arrays = dict(arrays)
        validate_transitions(self.arrays, self.obs_dim)
        self.dataset_ids = tuple(dataset_ids)

    def __len__(self) -> int:
        return len(self.arrays["action"])

    def fill(self, buffer: ReplayBuffer, n_steps: int) -> None:
        """Load the whole dataset; refuse a buffer too small to hold it (data would be dropped)."""
        if len(self) > buffer.capacity:
            raise ConfigError(
                f"replay_capacity = {buffer.capacity}: the offline dataset has {len(self)} "
                "transitions; raise replay_capacity to at least that"
            )
        buffer.extend(self.arrays)

    def step(self, buffer: ReplayBuffer, policy: Policy) -> Sequence[EpisodeRecord]:
        """Offline: no new data."""
        return ()

    def on_update(self, step: int) -> None:
        """Offline: nothing to do."""
