"""The exploration wrapper: clipped to the action bounds, Gaussian and OU statistics."""

import numpy as np
import pytest

from lcpipe.sim.controllers import ExplorationPolicy


class Constant:
    name = "constant"

    def __init__(self, value):
        self.value = value

    def act(self, fields):
        return np.full(len(fields["episode_id"]), self.value)


def fields(n, episode=None):
    return {"episode_id": np.arange(n) if episode is None else episode}


def test_gaussian_noise_has_its_std_and_is_clipped():
    policy = ExplorationPolicy(Constant(0.0), "gaussian", 0.1, 0.5, np.random.default_rng(0))
    a = policy.act(fields(200_000))
    assert a.std() == pytest.approx(0.1, rel=0.02) and abs(a.mean()) < 1e-3
    edge = ExplorationPolicy(Constant(0.45), "gaussian", 0.2, 0.5, np.random.default_rng(0))
    b = edge.act(fields(10_000))
    assert b.max() == 0.5 and b.min() >= -0.5


def test_ou_noise_is_correlated_per_episode_with_stationary_std():
    dt, theta, std = 0.1, 1.0, 0.1
    policy = ExplorationPolicy(
        Constant(0.0), "ou", std, 10.0, np.random.default_rng(1), dt_s=dt, ou_theta_per_s=theta
    )
    episodes = np.arange(2000)
    series = np.stack([policy.act(fields(2000, episodes)) for _ in range(200)])
    late = series[100:]
    assert late.std() == pytest.approx(
        std * np.sqrt(1 / (1 - (1 - theta * dt) ** 2) * 2 * theta * dt), rel=0.05
    )
    lag1 = np.corrcoef(late[:-1].ravel(), late[1:].ravel())[0, 1]
    assert lag1 == pytest.approx(1 - theta * dt, abs=0.02)
    # A new episode starts from zero noise state.
    fresh = policy.act(fields(1, np.array([10_000])))
    assert abs(fresh[0]) < 5 * std * np.sqrt(2 * theta * dt)
