"""Per policy x scenario summaries: counts, rates, means over completed, bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from lcpipe.eval.config import MetricsConfig
from lcpipe.eval.metrics import (
    ATTEMPT_RATES,
    COMPLETED_MEAN_METRICS,
    bootstrap_means,
    concat_columns,
    episode_metrics,
    summarize,
    with_labels,
)


def fake_episodes(n: int, seed: int, completion: float = 0.8) -> dict[str, np.ndarray]:
    """Episode-metric columns with random values (for statistics, not physics)."""
    rng = np.random.default_rng(seed)
    outcome = np.where(rng.random(n) < completion, "completed", "aborted").astype("<U10")
    cols: dict[str, np.ndarray] = {
        "episode_id": np.arange(n, dtype=np.uint64),
        "kind": np.zeros(n, dtype=np.int64),
        "outcome": outcome,
    }
    for m in COMPLETED_MEAN_METRICS:
        cols[m] = rng.gamma(4.0, 1.0, n)
    cols["iso11270_comfort"] = rng.random(n) < 0.7
    cols["completed_within_5s"] = (outcome == "completed") & (cols["duration_s"] <= 5.0)
    return cols


def test_outcome_rates(outcome_rows: dict[str, np.ndarray]) -> None:
    s = summarize(with_labels(episode_metrics(outcome_rows), policy="pd", scenario="paper"))
    assert s["policy"].tolist() == ["pd"] and s["scenario"].tolist() == ["paper"]
    assert s["n_attempted"][0] == 4
    assert s["n_completed"][0] == 1
    assert s["n_unfinished"][0] == 1
    for name in ("completion_rate", "abort_rate", "collision_rate", "truncation_rate"):
        assert s[name][0] == pytest.approx(0.25), name
    assert s["completed_within_5s_rate"][0] == pytest.approx(0.25)
    # Means are over the completed lane change only: the 3 s quintic.
    assert s["duration_s_mean"][0] == pytest.approx(3.0)
    assert s["duration_s_p95"][0] == pytest.approx(3.0)
    assert s["iso11270_comfort_rate"][0] == pytest.approx(1.0)


def test_means_and_rates_with_ci_columns() -> None:
    eps = fake_episodes(300, seed=1)
    s = summarize(eps)
    done = eps["outcome"] == "completed"
    assert s["completion_rate"][0] == pytest.approx(done.mean())
    assert s["R_mean"][0] == pytest.approx(eps["R"][done].mean())
    assert s["duration_s_p95"][0] == pytest.approx(np.percentile(eps["duration_s"][done], 95))
    names = [*ATTEMPT_RATES, "iso11270_comfort_rate"] + [
        f"{m}_mean" for m in COMPLETED_MEAN_METRICS
    ]
    for name in names:
        lo, hi = s[f"{name}_ci_lo"][0], s[f"{name}_ci_hi"][0]
        assert lo <= s[name][0] <= hi, name
        if name not in ("truncation_rate", "collision_rate"):  # none of those here
            assert lo < hi, name


def test_ci_shrinks_with_more_data() -> None:
    small, large = summarize(fake_episodes(30, seed=2)), summarize(fake_episodes(3000, seed=2))
    for name in ("completion_rate", "R_mean", "duration_s_mean", "peak_lat_accel_mps2_mean"):
        w_small = small[f"{name}_ci_hi"][0] - small[f"{name}_ci_lo"][0]
        w_large = large[f"{name}_ci_hi"][0] - large[f"{name}_ci_lo"][0]
        assert w_large < 0.3 * w_small, name  # ~ 1/sqrt(100) = 0.1 expected


def test_same_seed_same_summary_other_seed_other_intervals() -> None:
    eps = fake_episodes(200, seed=3)
    a, b = summarize(eps), summarize(eps)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    c = summarize(eps, cfg=MetricsConfig(bootstrap_seed=1))
    assert c["R_mean"][0] == a["R_mean"][0]
    assert c["R_mean_ci_lo"][0] != a["R_mean_ci_lo"][0]


def test_groups_in_order_of_appearance_and_independent_of_each_other() -> None:
    a = with_labels(fake_episodes(100, seed=4), policy="rl", scenario="paper")
    b = with_labels(fake_episodes(50, seed=5), policy="pd", scenario="paper")
    c = with_labels(fake_episodes(80, seed=6), policy="rl", scenario="curved")
    s = summarize(concat_columns([a, b, c]))
    assert list(zip(s["policy"], s["scenario"], strict=True)) == [
        ("rl", "paper"),
        ("pd", "paper"),
        ("rl", "curved"),
    ]
    assert s["n_attempted"].tolist() == [100, 50, 80]
    alone = summarize(b)
    for k in alone:
        np.testing.assert_array_equal(alone[k], s[k][1:2], err_msg=k)


def test_kind_and_unfinished_are_excluded() -> None:
    eps = fake_episodes(40, seed=7)
    eps["kind"][:10] = 1
    eps["outcome"][10:15] = "unfinished"
    s = summarize(eps)
    assert s["n_attempted"][0] == 25 and s["n_unfinished"][0] == 5
    assert summarize(eps, kind=1)["n_attempted"][0] == 10
    assert summarize(eps, kind=None)["n_attempted"][0] == 35


def test_no_completed_gives_nan_means_and_constant_gives_point_interval() -> None:
    eps = fake_episodes(20, seed=8, completion=0.0)
    s = summarize(eps)
    assert s["completion_rate"][0] == 0.0
    assert s["completion_rate_ci_lo"][0] == 0.0 and s["completion_rate_ci_hi"][0] == 0.0
    assert np.isnan(s["R_mean"][0]) and np.isnan(s["R_mean_ci_lo"][0])
    assert np.isnan(s["duration_s_p95"][0])
    assert len(summarize(fake_episodes(0, seed=0))["policy"]) == 0


def test_bootstrap_matches_explicit_resampling() -> None:
    rng = np.random.default_rng(9)
    n, m, b = 37, 3, 500
    x = rng.normal(size=(n, m))
    valid = rng.random((n, m)) < 0.7
    mean, lo, hi = bootstrap_means(x, valid, resamples=b, level=0.9, rng=np.random.default_rng(11))
    idx = np.random.default_rng(11).integers(0, n, size=(b, n))
    explicit = np.empty((b, m))
    for r in range(b):
        for j in range(m):
            sel = idx[r][valid[idx[r], j]]
            explicit[r, j] = x[sel, j].mean()
    np.testing.assert_allclose(mean, [x[valid[:, j], j].mean() for j in range(m)])
    np.testing.assert_allclose(lo, np.percentile(explicit, 5, axis=0))
    np.testing.assert_allclose(hi, np.percentile(explicit, 95, axis=0))


def test_bootstrap_blocks_do_not_change_the_result() -> None:
    x = np.random.default_rng(12).normal(size=(50, 2))
    valid = np.ones_like(x, dtype=bool)
    one = bootstrap_means(x, valid, resamples=300, level=0.95, rng=np.random.default_rng(1))
    blocked = bootstrap_means(
        x, valid, resamples=300, level=0.95, rng=np.random.default_rng(1), max_block=50 * 7
    )
    for u, v in zip(one, blocked, strict=True):
        np.testing.assert_allclose(u, v)
