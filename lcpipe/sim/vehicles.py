"""Vehicle state as a struct of arrays: one entry per live vehicle of every world side by side.

No Python object per vehicle: every field is a numpy array of the same length, vehicles of all
worlds are stored together (``world`` says which), and the step works on whole arrays.
"""

from __future__ import annotations

import numpy as np

from lcpipe.data.schemas import LaneChangeStatus

#: The ``LaneChangeStatus`` values as numpy integers for the step's status checks: numpy compares
#: an array with an ``IntEnum`` member ~6 µs slower than with a numpy integer (bench_ops.py).
LANE_KEEPING = np.int64(LaneChangeStatus.LANE_KEEPING)
WAITING_FOR_GAP = np.int64(LaneChangeStatus.WAITING_FOR_GAP)
CHANGING_LANES = np.int64(LaneChangeStatus.CHANGING_LANES)
RETURNING = np.int64(LaneChangeStatus.RETURNING)

FLOAT_FIELDS = (
    "s_m",
    "d_m",
    "heading_rad",
    "yaw_rate_radps",
    "speed_mps",
    "accel_mps2",  # longitudinal acceleration applied in the last step
    "desired_speed_mps",
    "timer_s",  # WAITING: time left for a gap; KEEPING: cooldown left
    "initial_deviation_m",  # lateral deviation to the target when the manoeuvre began
)
INT_FIELDS = (
    "world",  # index of the world the vehicle lives in
    "vehicle_id",  # unique within its world (1, 2, ...)
    "status",  # lcpipe.data.schemas.LaneChangeStatus
    "origin_lane",
    "target_lane",  # the current lane while keeping
    "episode_id",  # 0 when not in a manoeuvre
    "episode_start_step",
    "episode_kind",  # lcpipe.data.schemas.AgentKind
    "rejected_logged",  # 1 once a GAP_REJECTED event was logged for the current command
    "remove",  # 1: removed at the start of the next step (collided)
)


class Vehicles:
    """Per-vehicle arrays of all worlds, packed as one float64 and one int64 2-d array (a row per
    field) so that selecting or appending vehicles is two numpy calls, not one per field. Each
    field is a view (``veh.s_m``) of its row, made once when the state is built (an attribute
    read, not a property call, in the hot path), and writable in place. Lateral fields are
    Frenet: ``d`` from the right road edge, ``heading`` relative to the lane direction."""

    __slots__ = ("floats", "ints", *FLOAT_FIELDS, *INT_FIELDS)

    def __init__(self, floats: np.ndarray, ints: np.ndarray) -> None:
        init = object.__setattr__
        init(self, "floats", floats)
        init(self, "ints", ints)
        for name, row in zip(FLOAT_FIELDS, floats, strict=True):
            init(self, name, row)
        for name, row in zip(INT_FIELDS, ints, strict=True):
            init(self, name, row)

    def __setattr__(self, name: str, value: np.ndarray) -> None:
        """Assigning a field writes its row in place (``veh.s_m = x``, ``veh.s_m += ds``)."""
        row = getattr(self, name)
        if value is not row:
            row[...] = value

    @classmethod
    def empty(cls) -> Vehicles:
        return cls(np.zeros((len(FLOAT_FIELDS), 0)), np.zeros((len(INT_FIELDS), 0), np.int64))

    @classmethod
    def new(cls, n: int, **values: np.ndarray) -> Vehicles:
        """``n`` vehicles; unspecified fields are zero."""
        veh = cls(np.zeros((len(FLOAT_FIELDS), n)), np.zeros((len(INT_FIELDS), n), np.int64))
        for name, value in values.items():
            getattr(veh, name)[:] = value
        return veh

    def __len__(self) -> int:
        return self.floats.shape[1]

    def take(self, index: np.ndarray) -> Vehicles:
        """A new state holding the vehicles at ``index`` (an integer index array)."""
        return Vehicles(np.take(self.floats, index, axis=1), np.take(self.ints, index, axis=1))

    def extend(self, other: Vehicles) -> Vehicles:
        """A new state with ``other``'s vehicles appended."""
        return Vehicles(
            np.concatenate([self.floats, other.floats], axis=1),
            np.concatenate([self.ints, other.ints], axis=1),
        )

    @property
    def is_agent(self) -> np.ndarray:
        """Vehicles under lateral control (changing lanes or returning)."""
        return self.status >= CHANGING_LANES
