"""Per-episode metrics against hand-made logs whose answers are known analytically."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from lcpipe.errors import DataFormatError
from lcpipe.eval.config import MetricsConfig
from lcpipe.eval.metrics import (
    REQUIRED_COLUMNS,
    concat_columns,
    episode_metrics,
    infer_dt,
    lateral_signals,
)
from lcpipe.eval.synthetic import lane_change_rows, quintic_lane_change, quintic_profile

D = 3.75  # lane change displacement [m]
T = 4.0  # quintic duration [s]


def quintic_accel(t: np.ndarray, duration: float = T, displacement: float = D) -> np.ndarray:
    """d''(t) of the rest-to-rest quintic, zero outside [0, duration]."""
    u = np.clip(t / duration, 0.0, 1.0)
    a = displacement / duration**2 * (60 * u - 180 * u**2 + 120 * u**3)
    return np.where((t >= 0) & (t <= duration), a, 0.0)


def r79_jerk(t: np.ndarray, window: float = 0.5) -> np.ndarray:
    """Centred moving average (over ``window``) of the analytic jerk, zero before and after."""
    return (quintic_accel(t + window / 2) - quintic_accel(t - window / 2)) / window


def test_quintic_duration_outcome_and_returns() -> None:
    rows = quintic_lane_change(T)
    m = episode_metrics(rows)
    assert len(m["episode_id"]) == 1
    assert m["outcome"][0] == "completed"
    assert m["duration_s"][0] == pytest.approx(4.0, abs=1e-12)
    assert m["n_steps"][0] == 40
    assert m["R_acce"][0] == pytest.approx(rows["r_acce"].sum(), rel=1e-12)
    assert m["R_rate"][0] == pytest.approx(rows["r_rate"].sum(), rel=1e-12)
    assert m["R_time"][0] == pytest.approx(rows["r_time"].sum(), rel=1e-12)
    total = rows["r_acce"].sum() + rows["r_rate"].sum() + rows["r_time"].sum()
    assert m["R"][0] == pytest.approx(total, rel=1e-12)
    assert m["completed_within_5s"][0]


def test_quintic_lateral_acceleration_matches_analytic_peak() -> None:
    m = episode_metrics(quintic_lane_change(T))
    analytic = 10 / np.sqrt(3) * D / T**2  # max of d'' of the quintic, 1.353 m/s^2
    assert m["peak_lat_accel_mps2"][0] == pytest.approx(analytic, rel=5e-3)
    # RMS of d'' over [0, T] is sqrt(120/7) D/T^2 (the samples are a Riemann sum of it).
    assert m["rms_lat_accel_mps2"][0] == pytest.approx(np.sqrt(120 / 7) * D / T**2, rel=2e-2)


def test_quintic_jerk_matches_half_second_average_of_analytic_jerk() -> None:
    rows = quintic_lane_change(T)
    m = episode_metrics(rows)
    # The half-second average of the analytic jerk, at the logged times: ~2.18 m/s^3 at t = 0.2 s
    # (its continuous peak, 2.31 at t = 0.25 s, falls between samples; the raw peak 60 D/T^3 =
    # 3.52 m/s^3 at t = 0 is what the average smooths).
    analytic = np.abs(r79_jerk(rows["time_s"])).max()
    assert m["peak_lat_jerk_mps3"][0] == pytest.approx(analytic, rel=1e-2)
    assert m["peak_lat_jerk_mps3"][0] < 60 * D / T**3
    assert m["iso11270_comfort"][0]


def test_mid_manoeuvre_jerk_and_acceleration_samples() -> None:
    rows = quintic_lane_change(T)
    sig = lateral_signals(rows)
    t = rows["time_s"]
    mid = int(np.argmin(np.abs(t - T / 2)))
    assert sig["lat_accel_mps2"][mid] == pytest.approx(0.0, abs=1e-9)
    assert sig["lat_jerk_mps3"][mid] == pytest.approx(r79_jerk(np.array([T / 2]))[0], rel=2e-2)
    np.testing.assert_allclose(sig["lat_accel_mps2"], quintic_accel(t), rtol=5e-3, atol=1e-9)


def test_peak_yaw_rate_is_the_column_maximum() -> None:
    rows = quintic_lane_change(T)
    m = episode_metrics(rows)
    assert m["peak_yaw_rate_radps"][0] == np.abs(rows["yaw_rate_radps"]).max()


def test_overshoot_zero_for_quintic_and_known_for_overshooting_profile() -> None:
    assert episode_metrics(quintic_lane_change(T))["lateral_overshoot_m"][0] == 0.0
    m = episode_metrics(quintic_lane_change(T, overshoot_m=0.3, settle_s=1.0))
    assert m["lateral_overshoot_m"][0] == pytest.approx(0.3, abs=1e-9)
    assert m["duration_s"][0] == pytest.approx(T)


def test_overshoot_of_a_rightward_change() -> None:
    t = np.arange(41) * 0.1
    profile = quintic_profile(t, (0.0, 3.0, 4.0), (1.5 * 3.75, 0.5 * 3.75 - 0.2, 0.5 * 3.75))
    rows = lane_change_rows(profile, origin_lane=1, target_lane=0)
    assert rows["initial_lateral_deviation_m"][0] < 0
    assert episode_metrics(rows)["lateral_overshoot_m"][0] == pytest.approx(0.2, abs=1e-9)


def test_fast_and_slow_changes_fail_comfort_and_time_limits() -> None:
    fast = episode_metrics(quintic_lane_change(1.5))
    assert fast["peak_lat_accel_mps2"][0] > 3.0
    assert not fast["iso11270_comfort"][0]
    assert fast["completed_within_5s"][0]
    slow = episode_metrics(quintic_lane_change(6.0))
    assert slow["iso11270_comfort"][0]
    assert not slow["completed_within_5s"][0]


def test_curved_road_lane_keeping_has_no_lateral_acceleration() -> None:
    rows = quintic_lane_change(T)
    kappa = 1 / 400.0
    v = rows["speed_mps"]
    rows["curvature_1pm"] = np.full_like(v, kappa)
    rows["yaw_rate_radps"] = rows["yaw_rate_radps"] + kappa * v
    straight = episode_metrics(quintic_lane_change(T))
    curved = episode_metrics(rows)
    assert curved["peak_lat_accel_mps2"][0] == pytest.approx(straight["peak_lat_accel_mps2"][0])
    # The yaw rate the reward sees includes the road's own rate.
    assert curved["peak_yaw_rate_radps"][0] > straight["peak_yaw_rate_radps"][0]


def test_outcomes_are_classified(outcome_rows: dict[str, np.ndarray]) -> None:
    m = episode_metrics(outcome_rows)
    assert m["episode_id"].tolist() == [10, 11, 12, 13, 14]
    assert m["outcome"].tolist() == ["completed", "aborted", "collided", "truncated", "unfinished"]
    assert m["completed"].tolist() == [True, False, False, False, False]
    assert m["collided"].tolist() == [False, False, True, False, False]
    assert m["vehicle_id"].tolist() == [1, 2, 3, 4, 5]
    assert m["n_steps"].tolist() == [30, 30, 30, 30, 31]  # the unfinished one has no final row
    assert not m["completed_within_5s"][1:].any()


@pytest.mark.parametrize("outcome", ["completed", "collided", "aborted", "truncated"])
def test_flags_on_final_row_or_last_action_row(outcome: str) -> None:
    for on_final in (True, False):
        rows = quintic_lane_change(3.0, outcome=outcome, flags_on_final=on_final)
        m = episode_metrics(rows, censor_log_end=False)
        assert m["outcome"].tolist() == [outcome]


def test_truncation_by_the_end_of_the_log_is_unfinished() -> None:
    t = np.arange(31) * 0.1
    partial = quintic_profile(t, (0.0, 3.0), (0.5 * 3.75, 1.0 * 3.75))
    early = lane_change_rows(partial, episode_id=1, outcome="truncated")
    at_end = lane_change_rows(partial, episode_id=2, outcome="truncated", start_step=10)
    rows = concat_columns([early, at_end])
    assert episode_metrics(rows)["outcome"].tolist() == ["truncated", "unfinished"]
    kept = episode_metrics(rows, censor_log_end=False)
    assert kept["outcome"].tolist() == ["truncated", "truncated"]
    # The log end is per shard when rows carry a shard column.
    rows["shard"] = np.repeat([0, 1], len(t))
    assert episode_metrics(rows)["outcome"].tolist() == ["unfinished", "unfinished"]


def test_row_order_does_not_matter(outcome_rows: dict[str, np.ndarray]) -> None:
    perm = np.random.default_rng(3).permutation(len(outcome_rows["step"]))
    shuffled = {k: v[perm] for k, v in outcome_rows.items()}
    a, b = episode_metrics(outcome_rows), episode_metrics(shuffled)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_pyarrow_table_input(outcome_rows: dict[str, np.ndarray]) -> None:
    table = pa.table(outcome_rows)
    a, b = episode_metrics(outcome_rows), episode_metrics(table)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_short_episodes_are_handled() -> None:
    full = quintic_lane_change(T)
    one = {k: v[:1].copy() for k, v in full.items()}
    one["episode_id"][:] = 1
    two = {k: v[:2].copy() for k, v in full.items()}
    two["episode_id"][:] = 2
    two["final"][:] = [False, True]
    two["aborted"][:] = [True, False]
    m = episode_metrics(concat_columns([one, two]), dt_s=0.1)
    assert m["outcome"].tolist() == ["unfinished", "aborted"]
    assert m["duration_s"].tolist() == pytest.approx([0.0, 0.1])
    assert m["peak_lat_jerk_mps3"][0] == 0.0
    for k in ("peak_lat_accel_mps2", "peak_lat_jerk_mps3", "rms_lat_accel_mps2", "R"):
        assert np.isfinite(m[k]).all(), k


def test_kind_filter() -> None:
    lc = quintic_lane_change(T, episode_id=1)
    ret = quintic_lane_change(2.0, episode_id=2, kind=1)
    rows = concat_columns([lc, ret])
    assert episode_metrics(rows)["episode_id"].tolist() == [1]
    assert episode_metrics(rows, kind=1)["episode_id"].tolist() == [2]
    assert episode_metrics(rows, kind=None)["kind"].tolist() == [0, 1]


def test_shards_are_told_apart_by_shard_column() -> None:
    a, b = quintic_lane_change(T, episode_id=7), quintic_lane_change(3.0, episode_id=7)
    rows = concat_columns([a, b])
    with pytest.raises(DataFormatError, match="shard"):
        episode_metrics(rows)
    rows["shard"] = np.repeat([0, 1], [len(a["step"]), len(b["step"])])
    m = episode_metrics(rows)
    assert m["shard"].tolist() == [0, 1]
    assert m["duration_s"].tolist() == pytest.approx([4.0, 3.0])


def test_dt_is_inferred_from_time_and_used_for_jerk() -> None:
    rows = quintic_lane_change(T, dt_s=0.05)
    assert infer_dt(rows) == pytest.approx(0.05)
    m = episode_metrics(rows)
    assert m["duration_s"][0] == pytest.approx(4.0)
    # 0.5 s at dt = 0.05 s is averaged over the odd sample count above it: 11 samples, 0.55 s.
    analytic = np.abs(r79_jerk(rows["time_s"], window=0.55)).max()
    assert m["peak_lat_jerk_mps3"][0] == pytest.approx(analytic, rel=1e-2)


def test_jerk_window_zero_gives_raw_central_difference() -> None:
    m = episode_metrics(quintic_lane_change(T), cfg=MetricsConfig(jerk_window_s=0.0))
    # Central differences of d'' at the start: (a(0.1) - a(0)) / (2 dt) on the held edge.
    assert m["peak_lat_jerk_mps3"][0] > 2.5


def test_missing_columns_and_empty_rows() -> None:
    rows = quintic_lane_change(T)
    del rows["r_time"]
    with pytest.raises(DataFormatError, match="r_time"):
        episode_metrics(rows)
    empty = {c: np.zeros(0) for c in REQUIRED_COLUMNS}
    m = episode_metrics(empty)
    assert all(len(v) == 0 for v in m.values())
    assert "peak_lat_accel_mps2" in m
