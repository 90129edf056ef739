"""Q overestimation against discounted Monte-Carlo returns of logged episodes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lcpipe.errors import DataFormatError
from lcpipe.rl.config import NetworkConfig
from lcpipe.rl.diagnostics import discounted_returns, episode_bounds, overestimation_report
from lcpipe.rl.qnet import QNetwork


def test_discounted_returns_restart_at_each_episode() -> None:
    reward = np.array([1.0, 1.0, 1.0, 2.0, 2.0])
    episode = np.array([7, 7, 7, 3, 3])
    g = discounted_returns(reward, episode, gamma=0.5)
    np.testing.assert_allclose(g, [1.75, 1.5, 1.0, 3.0, 2.0])


def test_interleaved_episodes_are_refused() -> None:
    with pytest.raises(DataFormatError, match="not contiguous"):
        episode_bounds(np.array([1, 1, 2, 1]))


def _constant_model(c: float) -> QNetwork:
    """Q(s, a) ≈ c everywhere: all weights 0, A ≈ −ε, C = c."""
    model = QNetwork(8, NetworkConfig())
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.b2[0] = -50.0  # softplus(−50) ≈ 0
        model.b2[1] = c
    return model


def test_report_compares_predictions_with_returns() -> None:
    n_ep, length = 4, 5
    episode = np.repeat(np.arange(n_ep), length)
    reward = -np.ones(n_ep * length, np.float32)
    terminated = np.zeros(n_ep * length, bool)
    terminated[length - 1 :: length][:3] = True  # the last episode is truncated
    arrays = {
        "obs": np.zeros((n_ep * length, 8), np.float32),
        "action": np.zeros(n_ep * length, np.float32),
        "reward": reward,
        "terminated": terminated,
        "truncated": ~terminated & np.r_[episode[1:] != episode[:-1], True],
        "episode_id": episode,
    }
    report = overestimation_report(_constant_model(-1.0), arrays, gamma=0.5)
    g = np.array([-1.9375, -1.875, -1.75, -1.5, -1.0])  # per episode, 0.5-discounted
    assert report["episodes"] == 3 and report["episodes_excluded"] == 1
    assert report["transitions"] == 15
    assert report["mean_return"] == pytest.approx(g.mean())
    assert report["q_bias"] == pytest.approx(-1.0 - g.mean(), abs=1e-4)
    assert report["c0_bias"] == pytest.approx(-1.0 - g[0], abs=1e-4)
    assert report["mean_c0"] == pytest.approx(-1.0)
    with_truncated = overestimation_report(
        _constant_model(-1.0), arrays, 0.5, include_truncated=True
    )
    assert with_truncated["episodes"] == 4
