"""Gap acceptance with numbers fixed by the rule g ≥ g_min + v·T + Δv²/(2·a)."""

import numpy as np
import pytest

from lcpipe.sim.gap import gap_acceptable

P = dict(max_accel_mps2=1.5, max_decel_mps2=3.0, time_headway_s=0.8, min_gap_m=3.0)


def accept(gap_lead, v_lead, gap_follow, v_follow, v=30.0):
    return bool(
        gap_acceptable(
            np.array([v]),
            np.array([gap_lead]),
            np.array([v_lead]),
            np.array([gap_follow]),
            np.array([v_follow]),
            **P,
        )[0]
    )


def test_slower_leader_needs_room_to_brake():
    need = 3.0 + 30.0 * 0.8 + 10.0**2 / (2 * 3.0)  # 43.67 m
    assert not accept(need - 0.5, 20.0, np.inf, 0.0)
    assert accept(need + 0.5, 20.0, np.inf, 0.0)


def test_faster_follower_needs_room_to_accelerate_away():
    need = 3.0 + 35.0 * 0.8 + 5.0**2 / (2 * 1.5)  # 39.33 m
    assert not accept(np.inf, 0.0, need - 0.5, 35.0)
    assert accept(np.inf, 0.0, need + 0.5, 35.0)


def test_empty_target_lane_is_accepted_and_tiny_gap_rejected():
    assert accept(np.inf, 0.0, np.inf, 0.0)
    assert not accept(2.0, 30.0, np.inf, 0.0)
    assert not accept(np.inf, 0.0, 2.0, 30.0)


@pytest.mark.parametrize("gap_follow, expected", [(30.0, True), (15.0, False)])
def test_simulator_accepts_or_rejects_the_same_gap(simulator, gap_follow, expected):
    """A commanded vehicle starts its manoeuvre only when the rule accepts its gap."""
    sim = simulator()
    # ego in lane 0 at 25 m/s; target-lane follower at 25 m/s, gap_follow behind (bumper to bumper)
    sim.add_vehicles([0, 0], [1, 0], [300.0 - gap_follow - 5.0, 300.0], [25.0, 25.0], [25.0, 25.0])
    ego = 2
    sim.command(0, ego, 1)
    sim.step(commands=False)
    started = sim.veh.status[sim.veh.vehicle_id == ego][0] == 2
    need = 3.0 + 25.0 * 0.8
    assert (gap_follow >= need) == expected
    assert started == expected
