"""The hand-written numpy update equals autograd on the torch QNetwork, value and gradient."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812 (the usual alias)

from lcpipe.rl.gradients import NetArrays, greedy_actions, loss_and_grad, td_target
from lcpipe.rl.optim import flatten_parameters
from lcpipe.rl.qnet import QNetwork
from lcpipe.rl.replay import Batch

from .conftest import make_config

DIM = 6


def _batch(n: int, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    f32 = np.float32
    return Batch(
        obs=rng.normal(2.0, 3.0, size=(n, DIM)).astype(f32),
        action=rng.uniform(-0.5, 0.5, n).astype(f32),
        reward=rng.uniform(-1.0, 0.0, n).astype(f32),
        next_obs=rng.normal(2.0, 3.0, size=(n, DIM)).astype(f32),
        terminated=(rng.random(n) < 0.3).astype(f32),
        truncated=np.zeros(n, f32),
    )


def _model(cfg, seed: int = 0) -> QNetwork:
    torch.manual_seed(seed)
    model = QNetwork(DIM, cfg.network)
    model.set_normalization(np.full(DIM, 2.0), np.full(DIM, 3.0))
    return model


def _autograd_loss(model: QNetwork, batch: Batch, y: np.ndarray, cfg) -> torch.Tensor:
    """The trainer's loss written plainly in torch, for autograd to differentiate."""
    h = model.heads(torch.from_numpy(batch.obs))
    a = torch.from_numpy(batch.action)
    q = h.C + h.A * (h.B - a) ** 2
    y_t = torch.from_numpy(np.asarray(y, np.float32))
    td = F.huber_loss(q, y_t, delta=cfg.huber_delta) if cfg.loss == "huber" else F.mse_loss(q, y_t)
    lam = cfg.offline.behaviour_constraint
    return td + lam * ((h.B - a) / model.a_max_cfg).square().mean() if lam > 0 else td


@pytest.mark.parametrize("activation", ["relu", "tanh", "elu", "silu"])
@pytest.mark.parametrize(("loss", "lam"), [("huber", 0.0), ("mse", 0.0), ("huber", 2.0)])
def test_gradient_equals_autograd(activation: str, loss: str, lam: float) -> None:
    cfg = make_config(
        loss=loss,
        huber_delta=0.3,  # some errors beyond delta, some within
        offline__behaviour_constraint=lam,
        network__activation=activation,
        network__hidden_ac=7,
        network__hidden_b=9,
    )
    batch = _batch(50)
    y = np.random.default_rng(1).uniform(-3.0, 1.0, 50).astype(np.float32)
    reference = _model(cfg)
    expected = _autograd_loss(reference, batch, y, cfg)
    expected.backward()

    model = _model(cfg)
    flatten_parameters(model)
    info = loss_and_grad(NetArrays(model), batch, y, cfg)

    assert info.loss == pytest.approx(expected.item(), rel=1e-5)
    q = reference.q(torch.from_numpy(batch.obs), torch.from_numpy(batch.action))
    assert info.mean_q == pytest.approx(q.mean().item(), rel=1e-5, abs=1e-6)
    for name, p in reference.named_parameters():
        want = torch.zeros_like(p) if p.grad is None else p.grad  # None: not used (w1_terminal)
        got = dict(model.named_parameters())[name].grad
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6, msg=name)
    assert reference.w1_terminal.grad is None  # s is never terminal: the flag's weights idle


def test_gradients_are_overwritten_not_accumulated() -> None:
    cfg = make_config()
    model = _model(cfg)
    flatten_parameters(model)
    net, batch = NetArrays(model), _batch(20)
    y = np.zeros(20, np.float32)
    loss_and_grad(net, batch, y, cfg)
    first = model.w1.grad.clone()
    loss_and_grad(net, batch, y, cfg)
    torch.testing.assert_close(model.w1.grad, first)


@pytest.mark.parametrize("activation", ["relu", "silu"])
def test_td_target_equals_the_torch_value_head(activation: str) -> None:
    cfg = make_config(network__activation=activation, gamma=0.8)
    target = _model(cfg, seed=3)
    batch = _batch(40)
    c_next = target.value(torch.from_numpy(batch.next_obs), torch.from_numpy(batch.terminated))
    expected = batch.reward + 0.8 * (1.0 - batch.terminated) * c_next.detach().numpy()
    np.testing.assert_allclose(td_target(NetArrays(target), batch, 0.8), expected, rtol=1e-5)


@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_greedy_actions_equal_the_torch_greedy_head(activation: str) -> None:
    cfg = make_config(network__activation=activation)
    model = _model(cfg, seed=5)
    net = NetArrays(model)
    for n in (1, 17, 64):  # sizes alternate, as agents (policy) and batches (update) do
        obs = _batch(n, seed=n).obs
        expected = model.greedy(torch.from_numpy(obs)).detach().numpy()
        np.testing.assert_allclose(greedy_actions(net, obs), expected, rtol=1e-5, atol=1e-7)
