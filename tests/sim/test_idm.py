"""IDM / IDM+ physics: equilibrium gap, free-road acceleration, hard braking."""

import numpy as np
import pytest

from lcpipe.sim.idm import equilibrium_gap_m, idm_acceleration
from lcpipe.sim.kinematics import ballistic_step

PARAMS = dict(
    accel_max_mps2=1.4,
    decel_comfort_mps2=2.0,
    time_headway_s=1.2,
    min_gap_m=2.0,
    accel_exponent=4.0,
)


@pytest.mark.parametrize("model", ["idm", "idm_plus"])
def test_follower_settles_at_equilibrium_gap(simulator, model):
    """A follower behind a constant-speed leader settles at s_e(v): (s0+vT)/√(1−(v/v0)^δ) for the
    IDM, s0 + vT for IDM+."""
    sim = simulator(f"idm.model='{model}'", "road.length_m=100000", "road.n_lanes=1")
    v_lead, v0_follow = 20.0, 30.0
    # Leader drives at its desired speed (zero acceleration); follower starts 80 m behind.
    sim.add_vehicles([0, 0], [0, 0], [80.0, 0.0], [v_lead, v_lead], [v_lead, v0_follow])
    for _ in range(2000):
        sim.step(commands=False)
    v = sim.veh
    lead, follow = (np.flatnonzero(v.vehicle_id == i)[0] for i in (1, 2))
    gap = v.s_m[lead] - v.s_m[follow] - sim.cfg.traffic.vehicle_length_m
    expected = equilibrium_gap_m(
        v_lead, v0_follow, time_headway_s=1.2, min_gap_m=2.0, accel_exponent=4.0, model=model
    )
    assert v.speed_mps[follow] == pytest.approx(v_lead, abs=0.01)
    assert gap == pytest.approx(expected, rel=0.01)
    if model == "idm":
        assert expected == pytest.approx((2.0 + 20.0 * 1.2) / np.sqrt(1 - (20 / 30) ** 4))


def test_free_road_acceleration_toward_desired_speed(simulator):
    sim = simulator("road.length_m=100000", "road.n_lanes=1")
    sim.add_vehicles([0], [0], [0.0], [10.0], [30.0])
    record = sim.step(commands=False)
    assert record.traffic["accel_mps2"][0] == pytest.approx(1.4 * (1 - (10 / 30) ** 4))
    speeds = []
    for _ in range(1200):
        speeds.append(sim.step(commands=False).traffic["speed_mps"][0])
    assert np.all(np.diff(speeds) >= 0)  # monotone approach, no overshoot
    assert speeds[-1] == pytest.approx(30.0, rel=0.01)
    assert speeds[-1] <= 30.0


@pytest.mark.parametrize("model", ["idm", "idm_plus"])
def test_follower_of_hard_braking_leader_never_collides_nor_reverses(model):
    """Leader brakes at 8 m/s² from 30 m/s to a stop; the IDM follower (physical limit 9 m/s²)
    starts at its equilibrium gap at 30 m/s and must stop behind it without moving backwards."""
    dt = 0.1
    s_lead, v_lead = 0.0, 30.0
    gap0 = float(equilibrium_gap_m(30.0, 33.0, time_headway_s=1.2, min_gap_m=2.0, model=model))
    s_f, v_f = -gap0 - 5.0, 30.0
    min_gap = np.inf
    for _ in range(400):
        a_f = idm_acceleration(
            np.array([v_f]),
            np.array([s_lead - s_f - 5.0]),
            np.array([v_lead]),
            33.0,
            model=model,
            decel_max_mps2=9.0,
            **PARAMS,
        )
        v_lead_new, dist_lead = ballistic_step(np.array([v_lead]), np.array([-8.0]), dt)
        v_f_new, dist_f = ballistic_step(np.array([v_f]), a_f, dt)
        assert dist_f[0] >= 0.0 and v_f_new[0] >= 0.0
        s_lead, v_lead = s_lead + dist_lead[0], v_lead_new[0]
        s_f, v_f = s_f + dist_f[0], v_f_new[0]
        min_gap = min(min_gap, s_lead - s_f - 5.0)
    assert v_f == 0.0 and v_lead == 0.0
    assert min_gap > 0.0
    assert s_lead - s_f - 5.0 == pytest.approx(min_gap, abs=0.5)  # stopped, not drifting


def test_ballistic_step_stops_within_step_without_reversing():
    v, dist = ballistic_step(np.array([0.5]), np.array([-9.0]), 0.1)
    assert v[0] == 0.0
    assert dist[0] == pytest.approx(0.5**2 / 18.0)
