"""Lane changes by the baseline controllers: target reached, comfort kept, aborts return."""

import numpy as np
import pytest

from lcpipe.data.schemas import EventKind

CURVED = "road.curves=[{start_m=0, length_m=5000, radius_m=600}]"


def run_until_done(sim, max_steps=400):
    rows, events = [], []
    for _ in range(max_steps):
        rec = sim.step(commands=False)
        rows.append(rec.agents)
        events.extend(rec.events["kind"].tolist())
        if EventKind.COMPLETED in events or EventKind.TRUNCATED in events:
            break
    agents = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    return agents, events


@pytest.mark.parametrize("policy", ["pd", "quintic"])
@pytest.mark.parametrize("road", ["straight", "curved"])
@pytest.mark.parametrize("target", [1, 2])
def test_baseline_completes_lane_change_within_comfort(simulator, policy, road, target):
    overrides = ["road.length_m=5000"] + ([CURVED] if road == "curved" else [])
    sim = simulator(*overrides, policy=policy)
    start_lane = 1 if target == 2 else 0
    sim.add_vehicles([0], [start_lane], [100.0], [30.0], [30.0])
    sim.command(0, 1, target)
    agents, events = run_until_done(sim)
    assert EventKind.GAP_ACCEPTED in events and EventKind.COMPLETED in events
    assert EventKind.COLLISION not in events and EventKind.ABORTED not in events
    # On the target-lane centre afterwards.
    lane_width = sim.cfg.road.lane_width_m
    assert sim.veh.d_m[sim.veh.vehicle_id == 1][0] == pytest.approx((target + 0.5) * lane_width)
    final = agents["final"]
    assert abs(agents["lateral_deviation_m"][final][0]) < sim.cfg.lane_change.done_lateral_error_m
    # Lateral acceleration relative to the lane: v·(ω − κ·v) within ISO comfort 3 m/s².
    act = ~final
    lat_accel = agents["speed_mps"][act] * (
        agents["yaw_rate_radps"][act] - agents["curvature_1pm"][act] * agents["speed_mps"][act]
    )
    assert np.max(np.abs(lat_accel)) <= 3.0
    duration_s = agents["elapsed_s"][final][0]
    assert 2.0 < duration_s < 8.0


def test_closing_gap_aborts_and_vehicle_returns_to_original_lane_centre(simulator):
    """A fast target-lane follower accelerating toward its 40 m/s desired speed closes the gap:
    the manoeuvre aborts and the ego ends on its original lane centre."""
    sim = simulator("road.length_m=3000", policy="pd")
    # ids: 1 = target-lane follower (lane 1), 2 = ego (lane 0); bumper gap 30 m, accepted at first.
    sim.add_vehicles([0, 0], [1, 0], [265.0, 300.0], [26.0, 25.0], [40.0, 25.0])
    sim.command(0, 2, 1)
    kinds = []
    for _ in range(300):
        kinds.extend(sim.step(commands=False).events["kind"].tolist())
    assert kinds.index(EventKind.GAP_ACCEPTED) < kinds.index(EventKind.ABORTED)
    assert EventKind.COLLISION not in kinds
    assert kinds.count(EventKind.COMPLETED) == 1  # the return manoeuvre
    ego = sim.veh.vehicle_id == 2
    assert sim.veh.d_m[ego][0] == pytest.approx(0.5 * sim.cfg.road.lane_width_m)
    assert sim.veh.status[ego][0] == 0


def test_episode_rows_chain_states_and_end_with_a_final_row(simulator):
    sim = simulator("road.length_m=5000")
    sim.add_vehicles([0], [0], [100.0], [30.0], [30.0])
    sim.command(0, 1, 1)
    agents, _ = run_until_done(sim)
    n = len(agents["final"])
    assert agents["final"].tolist() == [False] * (n - 1) + [True]
    assert agents["step_index"].tolist() == list(range(n))
    assert agents["terminated"][-1] and not agents["terminated"][:-1].any()
    # Rewards of each action row are computed on the next row's state (paper eqs. 3-5).
    np.testing.assert_allclose(agents["r_rate"][:-1], -np.abs(agents["yaw_rate_radps"][1:]))
    np.testing.assert_allclose(
        agents["r_time"][:-1], -0.05 * np.abs(agents["lateral_deviation_m"][1:])
    )
    np.testing.assert_allclose(
        agents["r_acce"][:-1], -np.abs(agents["action_yaw_accel_radps2"][:-1])
    )


def test_pass_slower_commands_only_vehicles_behind_a_slower_leader(simulator):
    sim = simulator("lane_change.decision='pass_slower'", "road.length_m=3000")
    # lane 0: a slow leader (20 m/s) 40 m ahead of a vehicle that wants 30 m/s;
    # lane 2: a vehicle alone on a free road.
    sim.add_vehicles(
        [0, 0, 0], [0, 0, 2], [300.0, 255.0, 300.0], [20.0, 25.0, 25.0], [20.0, 30.0, 25.0]
    )
    kinds, who = [], []
    for _ in range(5):
        ev = sim.step().events
        kinds += ev["kind"].tolist()
        who += ev["vehicle_id"].tolist()
    commanded = {v for k, v in zip(kinds, who, strict=True) if k == EventKind.COMMANDED}
    assert commanded == {2}
    ego = sim.veh.vehicle_id == 2
    assert sim.veh.target_lane[ego][0] == 1  # to the left lane, to pass


class SteerRight:
    name = "steer-right"

    def act(self, fields):
        return np.full(len(fields["speed_mps"]), -0.3)


def test_leaving_the_road_is_a_collision_with_the_road_edge(simulator):
    sim = simulator("road.length_m=5000")
    sim.policy = SteerRight()
    sim.add_vehicles([0], [0], [100.0], [30.0], [30.0])
    sim.command(0, 1, 1)  # commanded left, steered right: off the road
    events = []
    for _ in range(100):
        ev = sim.step(commands=False).events
        events += list(zip(ev["kind"].tolist(), ev["other_vehicle_id"].tolist(), strict=True))
    assert (EventKind.COLLISION, 0) in events
    assert len(sim.veh) == 0  # removed after the crash
