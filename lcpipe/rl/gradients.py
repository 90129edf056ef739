"""One TD update's arithmetic — the target, the loss and its gradient — in numpy, by hand.

The nets are tiny (6,605 parameters), so an update is bound by the fixed cost of each array
operation, not by arithmetic. On the 2-core development machine a torch operation on a batch-size
vector costs ~5-10 µs and a numpy one ~1 µs, and autograd adds its own bookkeeping; an update
has ~60 such operations. So the trainer's update is written out here in numpy on zero-copy views
of the torch parameters and their flat gradient buffer (:func:`lcpipe.rl.optim.flatten_parameters`),
and Adam then runs on that buffer. ``benchmarks/bench_train.py`` measures it. The torch
:class:`~lcpipe.rl.qnet.QNetwork` stays the model's definition (inference, checkpoints, the
policies); ``tests/rl/test_gradients.py`` checks this file's values and every gradient against
it and autograd.

The loss, for a batch of n transitions with targets y (constants):

    q    = C + A·(B − a)²                                      paper eq. (7), s never terminal
    loss = mean(huber_δ(q − y))  or  mean((q − y)²)
         + λ · mean(((B − a) / a_max_cfg)²)                    optional behaviour constraint
    y    = r + γ·(1 − terminated)·C_target(s′, terminated)    TD target, truncation bootstraps

with the heads of QNetwork: A = −ε − softplus(o_A), C = o_C, B = a_max·tanh(u),
u = a_pre·β/a_max, β = softplus(o_β), a_max = lo + (a_max_cfg − lo)·sigmoid(o_max). Writing
t = tanh(u), the derivatives of B are

    ∂B/∂a_pre = (1 − t²)·β,   ∂B/∂β = (1 − t²)·a_pre,   ∂B/∂a_max = t − (1 − t²)·u.

The terminal flag's weights get a zero gradient: s is never terminal, so they take no part in
Q(s, a) (C_target(s′) reads them, without gradient).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lcpipe.rl.config import TrainConfig
from lcpipe.rl.qnet import A_MAX_FLOOR, QNetwork
from lcpipe.rl.replay import Batch

Array = np.ndarray


def _sigmoid(x: Array) -> Array:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # = 1 / (1 + e^-x), without overflow


def _softplus(x: Array) -> Array:
    return np.logaddexp(0.0, x)  # log(1 + e^x)


#: Per activation: the forward h = act(z), and dL/dz from dL/dh (overwritten), z and h.
_ACTIVATIONS: dict[str, tuple[Callable[[Array], Array], Callable[[Array, Array, Array], Array]]] = {
    "relu": (
        lambda z: np.maximum(z, 0.0),
        lambda d_h, z, h: np.multiply(d_h, z > 0, out=d_h),
    ),
    "tanh": (np.tanh, lambda d_h, z, h: np.multiply(d_h, 1.0 - h * h, out=d_h)),
    "elu": (
        lambda z: np.where(z > 0, z, np.expm1(np.minimum(z, 0.0))),
        lambda d_h, z, h: np.multiply(d_h, np.where(z > 0, 1.0, h + 1.0), out=d_h),
    ),
    "silu": (
        lambda z: z * _sigmoid(z),
        lambda d_h, z, h: np.multiply(d_h, (s := _sigmoid(z)) * (1.0 + z * (1.0 - s)), out=d_h),
    ),
}


@dataclass(frozen=True)
class LossInfo:
    """One update's loss and its pieces."""

    loss: float  # td_loss + λ · bc_loss, what is minimized
    td_loss: float
    bc_loss: float | None  # None when λ = 0
    mean_q: float  # mean Q(s, a) of the batch


class NetArrays:
    """Zero-copy numpy views of a :class:`QNetwork`'s parameters, buffers and (where set)
    gradients, made once: they follow every in-place change of the torch tensors (Adam steps,
    target updates, ``load_state_dict``)."""

    def __init__(self, model: QNetwork) -> None:
        self.model = model
        self.p = {name: t.detach().numpy() for name, t in model.named_parameters()}
        self.p.update({name: t.numpy() for name, t in model.named_buffers()})
        self.grad = {
            name: t.grad.numpy() for name, t in model.named_parameters() if t.grad is not None
        }
        self.act, self.act_backward = _ACTIVATIONS[model.cfg.activation]


def td_target(target: NetArrays, batch: Batch, gamma: float) -> Array:
    """y = r + γ·(1 − terminated)·C_target(s′, terminated) (QNetwork.value, in numpy)."""
    p = target.p
    c = target.model.c_units
    terminated = batch.terminated
    z = (batch.next_obs - p["obs_mean"]) / p["obs_std"] @ p["w1"][:, c]
    z += p["b1"][c]
    z += terminated[:, None] * p["w1_terminal"]
    c_next = target.act(z) @ p["w2"][c] + p["b2"][1]
    return batch.reward + gamma * (1.0 - terminated) * c_next


def loss_and_grad(net: NetArrays, batch: Batch, y: Array, cfg: TrainConfig) -> LossInfo:
    """The loss of ``net`` on ``batch`` against the targets ``y``; its gradient is written into
    the parameters' ``.grad`` (overwritten, not accumulated)."""
    p, grad = net.p, net.grad
    action = batch.action
    n = len(action)
    a_max_cfg = net.model.a_max_cfg
    lo = a_max_cfg * A_MAX_FLOOR
    mask = p["block_mask"]

    # forward: the five heads in one wide hidden layer (see QNetwork), then eq. (7)
    x = (batch.obs - p["obs_mean"]) / p["obs_std"]
    z = x @ p["w1"]
    z += p["b1"]
    h = net.act(z)
    out = h @ (p["w2"] * mask).T
    out += p["b2"]
    o_a, o_c, o_pre, o_beta, o_max = out.T
    s_max = _sigmoid(o_max)
    a_max = s_max * (a_max_cfg - lo) + lo
    beta = _softplus(o_beta)
    u = o_pre * beta / a_max
    t = np.tanh(u)
    A = -cfg.network.a_epsilon - _softplus(o_a)
    diff = a_max * t - action  # B − a
    q = o_c + A * diff * diff
    err = q - y
    if cfg.loss == "huber":
        delta = cfg.huber_delta
        abs_err = np.abs(err)
        td = np.where(abs_err < delta, 0.5 * err * err, delta * (abs_err - 0.5 * delta)).mean()
        d_q = np.clip(err, -delta, delta) / n
    else:
        td = np.mean(err * err)
        d_q = 2.0 * err / n
    lam = cfg.offline.behaviour_constraint
    d_b = 2.0 * d_q * A * diff
    bc = None
    if lam > 0.0:
        bc = float(np.mean(diff * diff)) / a_max_cfg**2
        d_b += (2.0 * lam / (n * a_max_cfg**2)) * diff

    # backward: the heads, the block-diagonal second layer, the shared first layer
    one_minus_t2 = 1.0 - t * t
    d_out = np.empty_like(out)
    d_out[:, 0] = -d_q * diff * diff * _sigmoid(o_a)  # A = −ε − softplus(o_A)
    d_out[:, 1] = d_q  # C = o_C
    d_out[:, 2] = d_b * one_minus_t2 * beta  # ∂B/∂a_pre
    d_out[:, 3] = d_b * one_minus_t2 * o_pre * _sigmoid(o_beta)  # ∂B/∂β · softplus′
    d_out[:, 4] = d_b * (t - one_minus_t2 * u) * (a_max_cfg - lo) * s_max * (1.0 - s_max)
    d_h = d_out @ mask  # each hidden unit receives its own head's output gradient
    np.sum(d_out, axis=0, out=grad["b2"])
    np.einsum("ij,ij->j", h, d_h, out=grad["w2"])
    d_h *= p["w2"]
    d_z = net.act_backward(d_h, z, h)
    np.sum(d_z, axis=0, out=grad["b1"])
    np.matmul(x.T, d_z, out=grad["w1"])
    grad["w1_terminal"][:] = 0.0
    td = float(td)
    loss = td if bc is None else td + lam * bc
    return LossInfo(loss=loss, td_loss=td, bc_loss=bc, mean_q=float(q.mean()))
