import numpy as np
import pytest

from lcpipe.config import CurveConfig, RoadConfig
from lcpipe.errors import ConfigError
from lcpipe.sim.road import Road


def test_arc_points_lie_on_the_circle():
    radius = 400.0
    road = Road(RoadConfig(length_m=1000.0, curves=(CurveConfig(200.0, 300.0, radius),)))
    s = np.linspace(210.0, 490.0, 15)
    for d in (1.875, 5.625):
        x, y, yaw = road.to_world(s, np.full_like(s, d), np.zeros_like(s))
        # Circle centre: at the curve start (200, 0) the road heads along +x and turns left.
        r = np.hypot(x - 200.0, y - radius)
        np.testing.assert_allclose(r, radius - d, atol=1e-3)
        np.testing.assert_allclose(yaw, (s - 200.0) / radius, atol=1e-4)
    assert road.curvature_1pm(np.array([100.0, 300.0, 600.0])) == pytest.approx([0, 1 / radius, 0])


def test_straight_road_world_equals_frenet():
    road = Road(RoadConfig())
    x, y, _ = road.to_world(np.array([10.0]), np.array([2.0]), np.array([0.0]))
    assert (x[0], y[0]) == (10.0, 2.0)
    assert road.lane_of(np.array([0.1, 3.8, 11.0])).tolist() == [0, 1, 2]


def test_overlapping_curves_are_rejected():
    with pytest.raises(ConfigError, match=r"road.curves\[1\].start_m"):
        Road(RoadConfig(curves=(CurveConfig(0.0, 300.0, 500.0), CurveConfig(100.0, 50.0, 500.0))))
