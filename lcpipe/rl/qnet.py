"""The quadratic Q-function approximator of Wang, Chan and de La Fortelle (2018), eq. (7).

    Q(s, a) = A(s) · (B(s) − a)² + C(s)

* ``A(s) = −(softplus(net_A(s)) + ε) < 0``, so Q is strictly concave in the action and its maximum
  over a is at ``a = B(s)`` with value ``C(s)`` (closed-form greedy action; NAF, Gu et al. 2016).
* ``C(s) = net_C([s, terminal flag])``: the state value, which also sees the terminal indicator.
* ``B(s)`` is built from three nets (paper Fig. 2, eq. 8):

  - ``a_pre(s)``: the preliminary yaw acceleration [rad/s²] (linear output);
  - ``β_sen(s) = softplus(net_β(s)) > 0``: the sensitivity factor;
  - ``a_max(s) = a_max_cfg · (φ + (1 − φ) · sigmoid(net_max(s)))`` in ``(0, a_max_cfg]``: the
    state-dependent bound (φ = 1e-3 keeps it away from 0 so the division below is safe);

  combined as ``B(s) = a_max(s) · tanh(a_pre(s) · β_sen(s) / a_max(s))``.

  The paper writes eq. (8) as ``max(a_pre · β_sen, a_max)``, which taken literally would make the
  action never smaller than the bound. We read it as a *bound*: B follows ``a_pre · β_sen`` for
  small values and saturates smoothly at ``±a_max(s)``, so ``|B(s)| ≤ a_max(s) ≤ a_max_cfg``
  always, with gradients everywhere (a hard clip would have none beyond the bound).

Every net is "two-layer" in the paper's sense (input → one hidden layer → scalar). Small nets on a
CPU are overhead-bound (each tensor operation costs microseconds whatever its size), so the five
heads are evaluated as ONE batched computation of few operations: a single wide first layer holds
all heads' hidden units side by side (one ``addmm``; only C's units read the terminal flag), and
the second layer is one block-diagonal ``linear`` (each hidden unit's weight into its own head,
spread over a (5, H) matrix by a fixed 0/1 mask, so each output reads only its own head's units).
Where only some heads are needed only their units are computed: the TD target needs C alone (100
of 650 hidden units), the greedy action B alone.

Observations are standardized inside the model with the dataset's mean and std, held as buffers so
they travel with the weights in the checkpoint.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (the usual alias)
from torch import Tensor, nn

from lcpipe.rl.config import NetworkConfig

#: Head order in the fused layers.
HEADS: tuple[str, ...] = ("A", "C", "a_pre", "beta", "a_max")
A_MAX_FLOOR = 1e-3  # φ: a_max(s) >= φ · a_max_cfg
_STD_FLOOR = 1e-6  # a field with a smaller std (a constant) is left unscaled

_ACTIVATIONS = {"relu": F.relu, "tanh": torch.tanh, "elu": F.elu, "silu": F.silu}


class QHeads(NamedTuple):
    """All coefficients of eq. (7) for a batch of states, each of shape (n,)."""

    A: Tensor  # curvature, < 0 [reward/(rad/s^2)^2]
    B: Tensor  # greedy yaw acceleration, |B| <= a_max [rad/s^2]
    C: Tensor  # value max_a Q(s, a) [reward]
    a_pre: Tensor  # preliminary yaw acceleration [rad/s^2]
    beta: Tensor  # sensitivity factor, > 0 [-]
    a_max: Tensor  # state-dependent bound, in (0, a_max_cfg] [rad/s^2]


class QNetwork(nn.Module):
    """Q(s, a) = A(s)·(B(s) − a)² + C(s) with the five heads fused (see the module docstring).

    Hidden units are laid out A | C | a_pre | beta | a_max (H = 2·hidden_ac + 3·hidden_b).
    Parameters: ``w1`` (obs_dim, H) first-layer weights of all heads, input-major; ``w1_terminal``
    (hidden_ac,) the terminal flag's weights into C's units; ``b1`` (H,); ``w2`` (H,) each hidden
    unit's weight into its own head's output; ``b2`` (5,) in :data:`HEADS` order.
    """

    def __init__(self, obs_dim: int, cfg: NetworkConfig) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.cfg = cfg
        self.a_max_cfg = float(cfg.a_max_radps2)
        self.activation = _ACTIVATIONS[cfg.activation]
        hac, hb = cfg.hidden_ac, cfg.hidden_b
        hidden = 2 * hac + 3 * hb
        self._units = [slice(0, hac), slice(hac, 2 * hac)] + [
            slice(2 * hac + k * hb, 2 * hac + (k + 1) * hb) for k in range(3)
        ]
        self.c_units = self._units[1]  # C's hidden units
        self.b_units = slice(2 * hac, hidden)  # the three B nets' hidden units
        self.w1 = nn.Parameter(torch.empty(obs_dim, hidden))
        self.w1_terminal = nn.Parameter(torch.empty(hac))
        self.b1 = nn.Parameter(torch.empty(hidden))
        self.w2 = nn.Parameter(torch.empty(hidden))
        self.b2 = nn.Parameter(torch.empty(len(HEADS)))
        mask = torch.zeros(len(HEADS), hidden)
        for k, units in enumerate(self._units):
            mask[k, units] = 1.0
        self.register_buffer("block_mask", mask, persistent=False)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """nn.Linear's default init, head by head (each head's own fan-in)."""
        with torch.no_grad():
            for k, units in enumerate(self._units):
                b = 1.0 / math.sqrt(self.obs_dim + (1 if k == 1 else 0))
                self.w1[:, units].uniform_(-b, b)
                self.b1[units].uniform_(-b, b)
                b = 1.0 / math.sqrt(units.stop - units.start)
                self.w2[units].uniform_(-b, b)
                self.b2[k].uniform_(-b, b)
            b = 1.0 / math.sqrt(self.obs_dim + 1)
            self.w1_terminal.uniform_(-b, b)

    def set_normalization(self, mean: np.ndarray | Tensor, std: np.ndarray | Tensor) -> None:
        """Store the observation mean and std (dataset statistics); tiny stds are left at 1."""
        mean_t = torch.as_tensor(np.asarray(mean, dtype=np.float32))
        std_t = torch.as_tensor(np.asarray(std, dtype=np.float32))
        if mean_t.shape != (self.obs_dim,) or std_t.shape != (self.obs_dim,):
            raise ValueError(
                f"normalization stats must have shape ({self.obs_dim},), got "
                f"{tuple(mean_t.shape)} and {tuple(std_t.shape)}"
            )
        std_t = torch.where(std_t > _STD_FLOOR, std_t, torch.ones_like(std_t))
        with torch.no_grad():
            self.obs_mean.copy_(mean_t)
            self.obs_std.copy_(std_t)

    # -- the pieces --------------------------------------------------------------------------

    def _hidden(self, obs: Tensor, terminal: Tensor | None, units: slice) -> Tensor:
        """Hidden activations of ``units`` for standardized ``obs`` (and the terminal flag)."""
        x = (obs - self.obs_mean) / self.obs_std
        if units == slice(None):
            z = torch.addmm(self.b1, x, self.w1)
            if terminal is not None:  # the flag feeds C's units only
                hac = self.cfg.hidden_ac
                w_t = F.pad(self.w1_terminal, (hac, self.w1.shape[1] - 2 * hac))
                z = torch.addr(z, terminal.to(z.dtype), w_t)
        else:
            z = torch.addmm(self.b1[units], x, self.w1[:, units])
            if terminal is not None and units == self.c_units:
                z = torch.addr(z, terminal.to(z.dtype), self.w1_terminal)
        return self.activation(z)

    def _b_head(
        self, o_pre: Tensor, o_beta: Tensor, o_max: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """B = a_max·tanh(a_pre·β/a_max) from the three B nets' outputs: eq. (8) as a bound."""
        beta = F.softplus(o_beta)
        lo = self.a_max_cfg * A_MAX_FLOOR
        a_max = torch.sigmoid(o_max) * (self.a_max_cfg - lo) + lo
        B = a_max * torch.tanh(o_pre * beta / a_max)
        return B, beta, a_max

    def heads(self, obs: Tensor, terminal: Tensor | None = None) -> QHeads:
        """All coefficients for observations (n, obs_dim) and terminal flags (n,) (None: all 0)."""
        h = self._hidden(obs, terminal, slice(None))
        out = F.linear(h, self.w2 * self.block_mask, self.b2)
        o_a, o_c, o_pre, o_beta, o_max = out.unbind(1)
        A = (-self.cfg.a_epsilon) - F.softplus(o_a)
        B, beta, a_max = self._b_head(o_pre, o_beta, o_max)
        return QHeads(A=A, B=B, C=o_c, a_pre=o_pre, beta=beta, a_max=a_max)

    def q(self, obs: Tensor, action: Tensor, terminal: Tensor | None = None) -> Tensor:
        """Q(s, a) of eq. (7), shape (n,). ``terminal`` defaults to 0 (s is not terminal)."""
        h = self.heads(obs, terminal)
        return torch.addcmul(h.C, h.A, (h.B - action).square())

    def forward(self, obs: Tensor, action: Tensor, terminal: Tensor | None = None) -> Tensor:
        """Same as :meth:`q`."""
        return self.q(obs, action, terminal)

    def greedy(self, obs: Tensor) -> Tensor:
        """The greedy action argmax_a Q(s, a) = B(s) [rad/s^2], shape (n,); only B is computed."""
        b = self.b_units
        h = self._hidden(obs, None, b)
        out_b = F.linear(h, (self.w2[b] * self.block_mask[2:, b]), self.b2[2:])
        return self._b_head(*out_b.unbind(1))[0]

    def value(self, obs: Tensor, terminal: Tensor | None = None) -> Tensor:
        """max_a Q(s, a) = C(s, terminal) [reward], shape (n,); only C is computed."""
        h = self._hidden(obs, terminal, self.c_units)
        return torch.mv(h, self.w2[self.c_units]) + self.b2[1]
