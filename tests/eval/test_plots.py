"""Plots produce non-empty PNG files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lcpipe.eval.metrics import concat_columns, episode_metrics, summarize, with_labels
from lcpipe.eval.plots import (
    moving_average,
    plot_learning_curve,
    plot_metric_distributions,
    plot_training_curves,
    plot_trajectories,
)
from lcpipe.eval.synthetic import quintic_lane_change
from lcpipe.eval.tables import learning_curve

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 10_000


def test_moving_average() -> None:
    np.testing.assert_allclose(moving_average(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1, 2, 4, 6])
    np.testing.assert_allclose(moving_average(np.array([1.0, np.nan, 3.0]), 3), [1, 1, 2])


def test_training_curves(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    step = np.arange(0, 40_000, 10)
    loss = {"step": step, "td_loss": 5 * np.exp(-step / 8000) + rng.gamma(2, 0.1, step.size)}
    n = 500
    comp = {
        "R_acce": -3 + 2 * np.linspace(0, 1, n) + rng.normal(0, 0.5, n),
        "R_rate": -2 + np.linspace(0, 1, n) + rng.normal(0, 0.3, n),
        "R_time": -5 + np.linspace(0, 1, n) + rng.normal(0, 0.5, n),
    }
    episodes = {"step": np.linspace(0, 40_000, n), "R": sum(comp.values()), **comp}
    assert_png(plot_training_curves(loss, episodes, tmp_path / "training.png"))


def test_trajectories_and_distributions(tmp_path: Path) -> None:
    by_policy = {
        "quintic 4 s": quintic_lane_change(4.0),
        "quintic 2.5 s": quintic_lane_change(2.5),
        "overshoot": quintic_lane_change(5.0, overshoot_m=0.3, settle_s=1.5),
    }
    assert_png(plot_trajectories(by_policy, tmp_path / "traj.png"))
    rng = np.random.default_rng(1)
    metrics = {}
    for p, base in (("pd", 4.0), ("quintic", 5.0), ("rl", 3.0)):
        durations = np.round(base + rng.uniform(-1, 1, 15), 1)
        rows = [quintic_lane_change(T, episode_id=i) for i, T in enumerate(durations)]
        metrics[p] = episode_metrics(concat_columns(rows))
    assert_png(plot_metric_distributions(metrics, tmp_path / "dist.png"))
    curve = learning_curve(
        {
            step: summarize(with_labels(m, policy="rl", scenario="paper"))
            for step, m in zip((1000, 2000, 3000), metrics.values(), strict=True)
        }
    )
    assert_png(plot_learning_curve(curve, tmp_path / "curve.png"))
