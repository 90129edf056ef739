"""The eq. (6) return of rest-to-rest quintic lane changes: the numbers in the metrics docstring."""

from __future__ import annotations

import numpy as np
import pytest

from lcpipe.eval.metrics import concat_columns, episode_metrics
from lcpipe.eval.synthetic import quintic_lane_change

DURATIONS = np.round(np.arange(2.0, 8.01, 0.1), 1)


@pytest.mark.parametrize(
    ("speed_mps", "best_s"), [(33.33, 4.2), (25.0, 4.7), (22.22, 4.8), (15.0, 5.6)]
)
def test_best_quintic_duration_under_paper_reward(speed_mps: float, best_s: float) -> None:
    rows = concat_columns(
        [quintic_lane_change(T, speed_mps=speed_mps, episode_id=i) for i, T in enumerate(DURATIONS)]
    )
    m = episode_metrics(rows)
    assert m["duration_s"] == pytest.approx(DURATIONS)
    assert DURATIONS[int(np.argmax(m["R"]))] == pytest.approx(best_s)
    # Faster manoeuvres pay more for yaw rate and yaw acceleration, slower ones for deviation.
    assert np.all(np.diff(m["R_acce"]) > 0) and np.all(np.diff(m["R_rate"]) > 0)
    assert np.all(np.diff(m["R_time"]) < 0)
