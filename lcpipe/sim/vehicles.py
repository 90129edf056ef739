"""Vehicle state as a struct of arrays: one entry per live vehicle of every world side by side.

No Python object per vehicle: every field is a numpy array of the same length, vehicles of all
worlds are stored together (``world`` says which), and the step works on whole arrays.
"""

from __future__ import annotations

import dataclasses
from enum import IntEnum

import numpy as np


class LaneChangeStatus(IntEnum):
    """What a vehicle is doing laterally (logged as ``lc_status``)."""

    KEEPING = 0  # lane keeping on a lane centre
    WAITING = 1  # commanded, waiting for an acceptable target-lane gap
    CHANGING = 2  # lane-change manoeuvre under the lateral controller
    RETURNING = 3  # aborted; steering back to the original lane centre


class EpisodeKind(IntEnum):
    LANE_CHANGE = 0
    RETURN = 1


@dataclasses.dataclass
class Vehicles:
    """Per-vehicle arrays. Lateral fields are Frenet: ``d`` from the right road edge, ``heading``
    relative to the lane direction."""

    world: np.ndarray  # int64, index of the world the vehicle lives in
    vehicle_id: np.ndarray  # int64, unique within its world (1, 2, ...)
    s_m: np.ndarray
    d_m: np.ndarray
    heading_rad: np.ndarray
    yaw_rate_radps: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray  # longitudinal acceleration applied in the last step
    desired_speed_mps: np.ndarray
    status: np.ndarray  # int64 LaneChangeStatus
    origin_lane: np.ndarray  # int64
    target_lane: np.ndarray  # int64 (the current lane while keeping)
    timer_s: np.ndarray  # WAITING: time left for a gap; KEEPING: cooldown left
    episode_id: np.ndarray  # int64, 0 when not in a manoeuvre
    episode_start_step: np.ndarray  # int64
    episode_kind: np.ndarray  # int64 EpisodeKind
    initial_deviation_m: np.ndarray  # lateral deviation to the target when the manoeuvre began
    rejected_logged: np.ndarray  # bool, a GAP_REJECTED event was logged for this command
    remove: np.ndarray  # bool, removed at the start of the next step (collided)

    @classmethod
    def empty(cls) -> Vehicles:
        kinds = {f.name: _dtype(f.name) for f in dataclasses.fields(cls)}
        return cls(**{name: np.zeros(0, dtype=dt) for name, dt in kinds.items()})

    def __len__(self) -> int:
        return len(self.s_m)

    def take(self, index: np.ndarray) -> Vehicles:
        """A new state holding the vehicles selected by a boolean mask or an index array."""
        return Vehicles(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})

    def extend(self, other: Vehicles) -> Vehicles:
        """A new state with ``other``'s vehicles appended."""
        return Vehicles(
            **{
                f.name: np.concatenate([getattr(self, f.name), getattr(other, f.name)])
                for f in dataclasses.fields(self)
            }
        )

    @property
    def is_agent(self) -> np.ndarray:
        """Vehicles under lateral control (changing lanes or returning)."""
        return self.status >= LaneChangeStatus.CHANGING


def _dtype(name: str) -> type:
    if name in ("rejected_logged", "remove"):
        return np.bool_
    if name in (
        "world",
        "vehicle_id",
        "status",
        "origin_lane",
        "target_lane",
        "episode_id",
        "episode_start_step",
        "episode_kind",
    ):
        return np.int64
    return np.float64
