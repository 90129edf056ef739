"""The replay buffer: ring insertion, seeded uniform sampling, validated bulk loading."""

from __future__ import annotations

import numpy as np
import pytest

from lcpipe.errors import DataFormatError
from lcpipe.rl.replay import ReplayBuffer

from .conftest import synthetic_arrays


def _batch(start: int, n: int, dim: int = 3) -> dict:
    ids = np.arange(start, start + n, dtype=np.float32)
    return {
        "obs": np.repeat(ids[:, None], dim, 1),
        "action": ids,
        "reward": -ids,
        "next_obs": np.repeat(ids[:, None] + 1, dim, 1),
        "terminated": ids % 2 == 0,
        "truncated": ids % 3 == 0,
    }


def test_ring_insertion_keeps_the_newest() -> None:
    buf = ReplayBuffer(capacity=10, obs_dim=3)
    buf.extend(_batch(0, 7))
    assert len(buf) == 7
    buf.add(**_batch(7, 6))
    assert len(buf) == 10 and buf.added == 13
    assert sorted(buf.arrays()["action"].tolist()) == list(range(3, 13))
    buf.extend(_batch(100, 25))  # more than the capacity at once
    assert sorted(buf.arrays()["action"].tolist()) == list(range(115, 125))


def test_columns_stay_aligned() -> None:
    buf = ReplayBuffer(capacity=50, obs_dim=3, seed=1)
    buf.extend(_batch(0, 40))
    b = buf.sample(200)
    a = b.action
    np.testing.assert_array_equal(b.obs[:, 0], a)
    np.testing.assert_array_equal(b.next_obs[:, 2], a + 1)
    np.testing.assert_array_equal(b.reward, -a)
    np.testing.assert_array_equal(b.terminated, (a % 2 == 0).astype(np.float32))
    np.testing.assert_array_equal(b.truncated, (a % 3 == 0).astype(np.float32))


def test_sampling_is_uniform_and_seeded() -> None:
    def draws(seed: int) -> np.ndarray:
        buf = ReplayBuffer(capacity=100, obs_dim=3, seed=seed)
        buf.extend(_batch(0, 100))
        return np.concatenate([buf.sample(1000).action for _ in range(20)])

    a, b = draws(5), draws(5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, draws(6))
    counts = np.bincount(a.astype(int), minlength=100)
    assert counts.min() > 120 and counts.max() < 290  # 200 expected per value


def test_extend_validates() -> None:
    buf = ReplayBuffer(capacity=100, obs_dim=8)
    arrays = synthetic_arrays(50)
    with pytest.raises(DataFormatError, match="missing arrays"):
        buf.extend({k: v for k, v in arrays.items() if k != "reward"})
    with pytest.raises(DataFormatError, match=r"obs has shape \(50, 4\), expected \(50, 8\)"):
        buf.extend({**arrays, "obs": arrays["obs"][:, :4]})
    with pytest.raises(DataFormatError, match=r"action has shape"):
        buf.extend({**arrays, "action": arrays["action"][:10]})
    bad = arrays["reward"].copy()
    bad[17] = np.nan
    with pytest.raises(DataFormatError, match="first at row 17"):
        buf.extend({**arrays, "reward": bad})
    assert len(buf) == 0
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4)


def test_obs_stats() -> None:
    buf = ReplayBuffer(capacity=1000, obs_dim=8)
    arrays = synthetic_arrays(500)
    buf.extend(arrays)
    mean, std = buf.obs_stats()
    np.testing.assert_allclose(mean, arrays["obs"].mean(0), atol=1e-5)
    np.testing.assert_allclose(std, arrays["obs"].std(0), atol=1e-5)
