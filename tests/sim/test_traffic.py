"""Traffic generation and long runs of the paper scenario."""

import numpy as np
import pytest

from lcpipe.data.schemas import EventKind
from lcpipe.sim.world import Simulator
from tests.conftest import baseline, make_scenario


def test_departures_and_desired_speeds_match_their_distributions():
    """Light traffic (no blocking): departure intervals U(5, 10) s, v0 U(80, 120) km/h."""
    cfg = make_scenario("run.worlds=20", "lane_change.command_rate_per_s=0")
    sim = Simulator(cfg, 1, baseline(cfg))
    times, worlds, lanes, v0 = [], [], [], []
    for _ in range(3000):
        rec = sim.step()
        entered = rec.events["kind"] == EventKind.ENTERED
        ids = rec.events["vehicle_id"][entered]
        w = rec.events["world"][entered]
        for wi, vid in zip(w, ids, strict=True):
            sel = (rec.traffic["world"] == wi) & (rec.traffic["vehicle_id"] == vid)
            times.append(rec.time_s)
            worlds.append(wi)
            lanes.append(rec.traffic["lane"][sel][0])
            v0.append(rec.traffic["desired_speed_mps"][sel][0])
    times, worlds, lanes = map(np.asarray, (times, worlds, lanes))
    intervals = []
    for wi in range(20):
        for lane in range(3):
            t = times[(worlds == wi) & (lanes == lane)]
            intervals.append(np.diff(t))
    intervals = np.concatenate(intervals)
    assert len(intervals) > 1500
    assert intervals.min() >= 5.0 - 0.1 - 1e-9 and intervals.max() <= 10.0 + 0.1 + 1e-9
    assert intervals.mean() == pytest.approx(7.5, abs=0.1)
    v0_kmh = np.asarray(v0) * 3.6
    assert v0_kmh.min() >= 80.0 and v0_kmh.max() <= 120.0
    assert v0_kmh.mean() == pytest.approx(100.0, abs=1.0)
    # Uniform: quartiles at 90, 100, 110 km/h.
    np.testing.assert_allclose(np.percentile(v0_kmh, [25, 50, 75]), [90, 100, 110], atol=1.5)


@pytest.mark.parametrize("policy", ["pd", "quintic"])
def test_long_paper_run_with_lane_changes_has_zero_collisions(policy):
    cfg = make_scenario("run.worlds=40", "lane_change.command_rate_per_s=0.05")
    sim = Simulator(cfg, 7, baseline(cfg, policy))
    kinds = []
    for _ in range(500):
        sim.step(commands=False)
    for _ in range(2500):
        kinds.append(sim.step().events["kind"])
    kinds = np.concatenate(kinds)
    assert np.count_nonzero(kinds == EventKind.COMPLETED) > 1000
    assert np.count_nonzero(kinds == EventKind.COLLISION) == 0


def test_vehicles_leave_at_road_end_and_on_road_count_is_paper_like():
    cfg = make_scenario("run.worlds=10")
    sim = Simulator(cfg, 3, baseline(cfg))
    counts = []
    for i in range(2000):
        rec = sim.step()
        assert np.all(rec.traffic["s_m"] < cfg.road.length_m)
        if i > 600:
            counts.append(len(rec.traffic["s_m"]) / 10)
    assert 12 < np.mean(counts) < 20  # about 16 vehicles on the road, as measured in SUMO


def test_same_seed_gives_identical_trajectories():
    def run(seed):
        cfg = make_scenario("run.worlds=3", "lane_change.command_rate_per_s=0.1")
        sim = Simulator(cfg, seed, baseline(cfg))
        return [sim.step() for _ in range(800)]

    a, b, c = run(5), run(5), run(6)
    for ra, rb in zip(a, b, strict=True):
        for topic in ("traffic", "agents", "events"):
            ta, tb = getattr(ra, topic), getattr(rb, topic)
            for key in ta:
                np.testing.assert_array_equal(ta[key], tb[key])
    assert not np.array_equal(a[-1].traffic["s_m"][:5], c[-1].traffic["s_m"][:5])
