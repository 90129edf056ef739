"""Adam on a flat parameter buffer matches torch.optim.Adam."""

from __future__ import annotations

import itertools

import pytest
import torch

from lcpipe.rl.config import NetworkConfig, OptimConfig
from lcpipe.rl.optim import FlatAdam, flatten_parameters, learning_rate
from lcpipe.rl.qnet import QNetwork


def _loss(model: QNetwork, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    obs, action = torch.randn(32, 8, generator=g), torch.rand(32, generator=g) - 0.5
    return model.q(obs, action).square().mean()


@pytest.mark.parametrize("fused", [True, False])
def test_flat_adam_matches_torch_adam(fused: bool) -> None:
    torch.manual_seed(0)
    ref = QNetwork(8, NetworkConfig(hidden_ac=12, hidden_b=10))
    flat_model = QNetwork(8, NetworkConfig(hidden_ac=12, hidden_b=10))
    flat_model.load_state_dict(ref.state_dict())
    opt_ref = torch.optim.Adam(ref.parameters(), lr=0.01)
    flat, grad = flatten_parameters(flat_model)
    opt = FlatAdam(flat, grad, lr=0.01)
    opt.use_fused = fused and opt.use_fused
    for step in range(5):
        opt_ref.zero_grad()
        _loss(ref, step).backward()
        opt_ref.step()
        opt.zero_grad()
        _loss(flat_model, step).backward()
        opt.step()
    for (name, a), b in zip(ref.named_parameters(), flat_model.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)


def test_gradients_accumulate_into_the_flat_buffer() -> None:
    model = QNetwork(8, NetworkConfig(hidden_ac=4, hidden_b=4))
    flat, grad = flatten_parameters(model)
    ptrs = [p.grad.data_ptr() for p in model.parameters()]
    _loss(model, 0).backward()
    assert [p.grad.data_ptr() for p in model.parameters()] == ptrs
    assert grad.abs().sum() > 0
    assert model.w1.data_ptr() == flat.data_ptr()


def test_clip_grad_norm() -> None:
    flat, grad = torch.zeros(4), torch.tensor([3.0, 4.0, 0.0, 0.0])
    opt = FlatAdam(flat, grad, lr=0.1)
    assert opt.clip_grad_norm(1.0) == pytest.approx(5.0)
    assert float(grad.norm()) == pytest.approx(1.0, rel=1e-5)
    assert opt.clip_grad_norm(0.0) == pytest.approx(1.0, rel=1e-5)  # 0: measure only


def test_state_round_trip() -> None:
    flat, grad = torch.zeros(3), torch.ones(3)
    a = FlatAdam(flat, grad, lr=0.1)
    a.step()
    b = FlatAdam(torch.zeros(3), torch.ones(3), lr=0.1)
    b.load_state_dict(a.state_dict())
    assert float(b.step_count) == 1.0
    with pytest.raises(ValueError, match="shape"):
        FlatAdam(torch.zeros(2), torch.zeros(2), lr=0.1).load_state_dict(a.state_dict())


def test_learning_rate_schedules() -> None:
    const = OptimConfig(lr=0.01)
    assert learning_rate(const, 1, 100) == learning_rate(const, 100, 100) == 0.01
    for kind in ("linear", "cosine"):
        cfg = OptimConfig(lr=0.01, lr_decay=kind, lr_end_fraction=0.1)
        assert learning_rate(cfg, 1, 101) == pytest.approx(0.01)
        assert learning_rate(cfg, 101, 101) == pytest.approx(0.001)
        rates = [learning_rate(cfg, s, 101) for s in range(1, 102)]
        assert all(a >= b for a, b in itertools.pairwise(rates))
    # halfway: the linear and the cosine schedule both sit at the midpoint lr * (1 + f) / 2
    for kind in ("linear", "cosine"):
        cfg = OptimConfig(lr=0.01, lr_decay=kind, lr_end_fraction=0.1)
        assert learning_rate(cfg, 51, 101) == pytest.approx(0.0055)
    # a quarter in: the cosine has fallen less than the line, (1 - cos(pi/4)) / 2 = 0.146 of it
    cos = OptimConfig(lr=0.01, lr_decay="cosine", lr_end_fraction=0.0)
    assert learning_rate(cos, 26, 101) == pytest.approx(0.01 * (1 - 0.1464466), rel=1e-5)
