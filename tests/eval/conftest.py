"""Factories of hand-made agent rows with known answers (straight road, constant speed)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from lcpipe.eval.metrics import concat_columns
from lcpipe.eval.synthetic import lane_change_rows, quintic_lane_change, quintic_profile

DT = 0.1
LANE = 3.75


@pytest.fixture
def quintic_rows() -> Callable[..., dict[str, np.ndarray]]:
    """Rows of a rest-to-rest quintic lane change (lane 0 -> 1) over ``duration_s``."""
    return quintic_lane_change


@pytest.fixture
def outcome_rows() -> dict[str, np.ndarray]:
    """Five episodes, one of each outcome, interleaved in time like a real log."""
    t = np.arange(31) * DT
    partial = quintic_profile(t, (0.0, 3.0), (0.5 * LANE, 1.0 * LANE))  # stops half way
    episodes = [
        quintic_lane_change(3.0, episode_id=10, vehicle_id=1, outcome="completed"),
        lane_change_rows(partial, episode_id=11, vehicle_id=2, outcome="aborted"),
        lane_change_rows(partial, episode_id=12, vehicle_id=3, outcome="collided"),
        lane_change_rows(partial, episode_id=13, vehicle_id=4, outcome="truncated"),
        # Still running when the log ends, 0.5 s after the others have ended.
        lane_change_rows(partial, episode_id=14, vehicle_id=5, outcome="unfinished", start_step=5),
    ]
    rows = concat_columns(episodes)
    order = np.lexsort((rows["vehicle_id"], rows["step"]))  # time order, vehicles interleaved
    return {k: v[order] for k, v in rows.items()}
