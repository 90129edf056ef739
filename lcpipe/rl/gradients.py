"""One TD update's arithmetic — the target, the loss and its gradient — in numpy, by hand.

The nets are tiny (6,605 parameters), so an update is bound by the fixed cost of each array
operation, not by arithmetic. On the 2-core development machine a torch operation on a
batch-size vector costs ~3 µs and a numpy one ~1 µs (``benchmarks/bench_ops.py``), and autograd
adds its own bookkeeping; an update has ~60 such operations. So the trainer's update is written
out here in numpy on zero-copy views of the torch parameters and their flat gradient buffer
(:func:`lcpipe.rl.optim.flatten_parameters`), and Adam then runs on that buffer
(``benchmarks/bench_train.py`` measures it). The torch :class:`~lcpipe.rl.qnet.QNetwork` stays
the model's definition (inference, checkpoints, the evaluated policies);
``tests/rl/test_gradients.py`` checks this file's values and every gradient against it and
autograd.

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


#: Per activation other than ReLU (which has a fast path in :meth:`NetArrays.activate`): the
#: forward h = act(z), and dL/dz from dL/dh (overwritten), z and h.
_ACTIVATIONS: dict[str, tuple[Callable[[Array], Array], Callable[[Array, Array, Array], Array]]] = {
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
    target updates, ``load_state_dict``). Also holds reusable work arrays, so an update
    allocates no batch × hidden array anew."""

    def __init__(self, model: QNetwork) -> None:
        self.model = model
        self.activation = model.cfg.activation
        self.p = {name: t.detach().numpy() for name, t in model.named_parameters()}
        self.p.update({name: t.numpy() for name, t in model.named_buffers()})
        self.grad = {
            name: t.grad.numpy() for name, t in model.named_parameters() if t.grad is not None
        }
        self.head_sizes = self.p["block_mask"].sum(axis=1).astype(np.int64)  # hidden units
        self._work: dict[tuple[str, tuple[int, ...]], Array] = {}
        self._zeros: dict[tuple[int, ...], Array] = {}

    def work(self, name: str, shape: tuple[int, ...], dtype: type = np.float32) -> Array:
        """A reusable array (contents undefined), one per ``name`` and ``shape``."""
        buf = self._work.get((name, shape))
        if buf is None:
            buf = self._work[name, shape] = np.empty(shape, dtype)
        return buf

    def hidden(
        self, obs: Array, units: slice, terminal: Array | None = None
    ) -> tuple[Array, Array, Array]:
        """(x1, z, h) of ``units`` for raw observations: x1 = [standardized obs, 1 (, flag)],
        z = x1 @ [w1; b1 (; w1_terminal)] the pre-activations, h = act(z). The bias (and the
        terminal flag, C's units only) ride in the one matrix product."""
        p, (n, d) = self.p, obs.shape
        rows = [p["w1"][:, units], p["b1"][None, units]]
        if terminal is not None:
            rows.append(p["w1_terminal"][None, :])
        x1 = self.work("x1", (n, d + len(rows) - 1))
        np.subtract(obs, p["obs_mean"], out=x1[:, :d])
        np.divide(x1[:, :d], p["obs_std"], out=x1[:, :d])
        x1[:, d] = 1.0
        if terminal is not None:
            x1[:, d + 1] = terminal
        w = np.concatenate(rows)
        z = np.matmul(x1, w, out=self.work("z", (n, w.shape[1])))
        return x1, z, self.activate(z)

    def activate(self, z: Array) -> Array:
        """h = act(z); ReLU as max(z, 0) against a zero array (against the scalar 0, numpy
        takes a path ~5× slower here: ``benchmarks/bench_ops.py``)."""
        if self.activation != "relu":
            return _ACTIVATIONS[self.activation][0](z)
        zeros = self._zeros.get(z.shape)
        if zeros is None:
            zeros = self._zeros[z.shape] = np.zeros(z.shape, np.float32)
        return np.maximum(z, zeros, out=self.work("h", z.shape))

    def activate_backward(self, d_h: Array, z: Array, h: Array) -> Array:
        """dL/dz from dL/dh (overwritten in place)."""
        if self.activation != "relu":
            return _ACTIVATIONS[self.activation][1](d_h, z, h)
        positive = np.greater(h, 0.0, out=self.work("positive", h.shape, bool))
        return np.multiply(d_h, positive, out=d_h)


def _b_head(
    o_pre: Array, o_beta: Array, o_max: Array, a_max_cfg: float
) -> tuple[Array, Array, Array, Array, Array]:
    """B = a_max·tanh(a_pre·β/a_max) from the B nets' outputs (QNetwork._b_head, eq. 8 read as
    a bound), with the intermediates the backward pass needs: (B, sigmoid(o_max), β, u, t)."""
    lo = a_max_cfg * A_MAX_FLOOR
    s_max = _sigmoid(o_max)
    a_max = s_max * (a_max_cfg - lo) + lo
    beta = _softplus(o_beta)
    u = o_pre * beta / a_max
    t = np.tanh(u)
    return a_max * t, s_max, beta, u, t


def greedy_actions(net: NetArrays, obs: Array) -> Array:
    """argmax_a Q(s, a) = B(s) [rad/s^2] for raw observations (QNetwork.greedy, in numpy)."""
    p, b = net.p, net.model.b_units
    _, _, h = net.hidden(obs, b)
    out = h @ (p["w2"][b] * p["block_mask"][2:, b]).T
    out += p["b2"][2:]
    return _b_head(*out.T, net.model.a_max_cfg)[0]


def td_target(target: NetArrays, batch: Batch, gamma: float) -> Array:
    """y = r + γ·(1 − terminated)·C_target(s′, terminated) (QNetwork.value, in numpy)."""
    p = target.p
    c = target.model.c_units
    _, _, h = target.hidden(batch.next_obs, c, batch.terminated)
    c_next = h @ p["w2"][c] + p["b2"][1]
    return batch.reward + gamma * (1.0 - batch.terminated) * c_next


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
    x1, z, h = net.hidden(batch.obs, slice(None))
    out = h @ (p["w2"] * mask).T
    out += p["b2"]
    o_a, o_c, o_pre, o_beta, o_max = out.T
    B, s_max, beta, u, t = _b_head(o_pre, o_beta, o_max, a_max_cfg)
    A = -cfg.network.a_epsilon - _softplus(o_a)
    diff = B - action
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
    d_h = np.repeat(d_out, net.head_sizes, axis=1)  # each unit gets its own head's gradient
    np.sum(d_out, axis=0, out=grad["b2"])
    np.einsum("ij,ij->j", h, d_h, out=grad["w2"])
    d_h *= p["w2"]
    d_z = net.activate_backward(d_h, z, h)
    d_w1b1 = np.matmul(x1.T, d_z, out=net.work("d_w1b1", (x1.shape[1], d_z.shape[1])))
    grad["w1"][:] = d_w1b1[:-1]
    grad["b1"][:] = d_w1b1[-1]
    grad["w1_terminal"][:] = 0.0
    td = float(td)
    loss = td if bc is None else td + lam * bc
    return LossInfo(loss=loss, td_loss=td, bc_loss=bc, mean_q=float(q.mean()))
