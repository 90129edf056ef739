"""The quadratic Q-function, paper eq. (7): its closed-form greedy action and its bounds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lcpipe.rl.config import NetworkConfig
from lcpipe.rl.qnet import QNetwork


def _model(obs_dim: int = 8, scale: float = 1.0, seed: int = 0, **cfg) -> QNetwork:
    """A paper-sized model with its weights scaled, so B, a_max and A span their ranges."""
    torch.manual_seed(seed)
    model = QNetwork(obs_dim, NetworkConfig(**cfg))
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(scale)
    return model


@pytest.mark.parametrize("scale", [1.0, 4.0])
def test_greedy_action_maximizes_q_on_a_dense_grid(scale: float) -> None:
    model = _model(scale=scale).double()  # float64: Q differences near the top are ~1e-8
    obs = torch.randn(64, 8, dtype=torch.float64) * 2.0
    grid = torch.linspace(-model.a_max_cfg, model.a_max_cfg, 2001, dtype=torch.float64)
    with torch.no_grad():
        h = model.heads(obs)
        q_grid = model.q(obs.repeat_interleave(len(grid), 0), grid.repeat(len(obs)))
        q_grid = q_grid.view(len(obs), len(grid))
        q_at_b = model.q(obs, h.B)
    best = grid[q_grid.argmax(dim=1)]
    spacing = float(grid[1] - grid[0])
    assert torch.all((h.B - best).abs() <= spacing / 2 + 1e-9)
    assert torch.all(q_at_b >= q_grid.max(dim=1).values)
    torch.testing.assert_close(q_at_b, h.C)  # max_a Q(s, a) = C(s)
    assert h.B.std() > 0.01  # the check is not vacuous: greedy actions vary


def test_a_is_strictly_negative() -> None:
    for scale in (1.0, 10.0, 100.0):
        model = _model(scale=scale)
        with torch.no_grad():
            a = model.heads(torch.randn(512, 8) * 3.0).A
        assert torch.all(a <= -model.cfg.a_epsilon)


@pytest.mark.parametrize("scale", [1.0, 10.0, 100.0])
def test_b_is_bounded_by_the_state_dependent_bound(scale: float) -> None:
    model = _model(scale=scale, a_max_radps2=0.5)
    with torch.no_grad():
        h = model.heads(torch.randn(512, 8) * 3.0)
    assert torch.all(h.a_max > 0.0) and torch.all(h.a_max <= 0.5)
    assert torch.all(h.B.abs() <= h.a_max * (1 + 1e-6))
    assert torch.all(h.beta >= 0.0)  # softplus; underflows to 0 only for extreme outputs
    assert torch.isfinite(h.B).all()


def test_b_follows_the_preliminary_action_below_the_bound() -> None:
    """B = a_max·tanh(a_pre·β/a_max) ≈ a_pre·β when |a_pre·β| ≪ a_max (eq. 8 read as a bound)."""
    model = _model()
    with torch.no_grad():
        h = model.heads(torch.randn(512, 8))
    small = (h.a_pre * h.beta).abs() < 0.05 * h.a_max
    assert small.any()
    torch.testing.assert_close(h.B[small], (h.a_pre * h.beta)[small], rtol=1e-2, atol=1e-5)


def test_partial_paths_match_the_full_computation() -> None:
    model = _model(scale=2.0)
    obs = torch.randn(100, 8)
    terminal = (torch.rand(100) < 0.5).float()
    with torch.no_grad():
        full = model.heads(obs, terminal)
        torch.testing.assert_close(model.value(obs, terminal), full.C)
        torch.testing.assert_close(model.greedy(obs), full.B)
        torch.testing.assert_close(model.value(obs), model.heads(obs).C)
        torch.testing.assert_close(model(obs, full.B, terminal), full.C)


def test_terminal_flag_feeds_c_only() -> None:
    model = _model()
    obs = torch.randn(50, 8)
    with torch.no_grad():
        h0 = model.heads(obs, torch.zeros(50))
        h1 = model.heads(obs, torch.ones(50))
        hn = model.heads(obs)
    for name in ("A", "B", "a_pre", "beta", "a_max"):
        torch.testing.assert_close(getattr(h0, name), getattr(h1, name))
    torch.testing.assert_close(h0.C, hn.C)
    assert not torch.allclose(h0.C, h1.C)


def test_heads_are_independent_nets() -> None:
    """The block-diagonal second layer: A's output has no gradient into the other heads' units."""
    model = _model()
    obs = torch.randn(16, 8)
    model.heads(obs).A.sum().backward()
    hac = model.cfg.hidden_ac
    assert torch.all(model.w1.grad[:, hac:] == 0) and torch.all(model.w2.grad[hac:] == 0)
    assert model.w1.grad[:, :hac].abs().sum() > 0


def test_observation_normalization_is_applied() -> None:
    model = _model()
    obs = torch.randn(20, 8)
    mean, std = np.arange(8, dtype=np.float32), np.full(8, 3.0, np.float32)
    with torch.no_grad():
        before = model.heads(obs).B
        model.set_normalization(mean, std)
        after = model.heads(obs * 3.0 + torch.from_numpy(mean)).B
    torch.testing.assert_close(before, after)
    with pytest.raises(ValueError, match="shape"):
        model.set_normalization(np.zeros(3), np.ones(3))


def test_constant_fields_are_not_scaled() -> None:
    model = _model()
    model.set_normalization(np.zeros(8), np.r_[np.ones(7), 0.0])
    assert model.obs_std[-1] == 1.0
