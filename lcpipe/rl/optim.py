"""Adam on one flat parameter vector, for networks so small that optimizer overhead dominates.

:func:`flatten_parameters` moves a module's parameters into one contiguous buffer (each parameter
becomes a view of it) and their gradients into another, so the optimizer step, the gradient-norm
clip and the target-network update are each one operation on one tensor instead of a loop over
parameters. Measured on the 2-core development machine (6,605 parameters): ``torch.optim.Adam``
spends ~120 µs per ``step()`` in Python bookkeeping, while the fused Adam kernel on the flat
buffer takes ~13 µs — more than the difference between meeting and missing the update-rate
target.

:class:`FlatAdam` is Adam (Kingma & Ba 2015) with bias correction, no weight decay, identical in
its arithmetic to ``torch.optim.Adam``. It calls ``torch._fused_adam_`` (the kernel behind
``torch.optim.Adam(fused=True)``) when this torch has it, else the same update written out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor, nn

from lcpipe.rl.config import OptimConfig


def learning_rate(cfg: OptimConfig, step: int, total_steps: int) -> float:
    """The learning rate of update ``step`` (1-based) of ``total_steps`` under ``cfg.lr_decay``:
    ``lr`` throughout, or from ``lr`` at step 1 down to ``lr · lr_end_fraction`` at the last
    step, linearly or along a half cosine."""
    if cfg.lr_decay == "none" or total_steps <= 1:
        return cfg.lr
    frac = min(max(step - 1, 0) / (total_steps - 1), 1.0)
    fall = frac if cfg.lr_decay == "linear" else 0.5 * (1.0 - math.cos(math.pi * frac))
    return cfg.lr * (1.0 - (1.0 - cfg.lr_end_fraction) * fall)


def flatten_parameters(module: nn.Module) -> tuple[Tensor, Tensor]:
    """Make ``module``'s parameters and their ``.grad`` views of two flat buffers; return both.

    Autograd then accumulates gradients in place into the flat gradient buffer: zero it with
    ``grad.zero_()``, never with ``module.zero_grad(set_to_none=True)``.
    """
    params = list(module.parameters())
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    grad = torch.zeros_like(flat)
    offset = 0
    for p in params:
        n = p.numel()
        p.data = flat[offset : offset + n].view_as(p)
        p.grad = grad[offset : offset + n].view_as(p)
        offset += n
    return flat, grad


class FlatAdam:
    """Adam on a flat parameter buffer and its gradient buffer (see the module docstring)."""

    def __init__(
        self,
        flat: Tensor,
        grad: Tensor,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.flat, self.grad = flat, grad
        self.lr, self.betas, self.eps = float(lr), betas, float(eps)
        self.exp_avg = torch.zeros_like(flat)
        self.exp_avg_sq = torch.zeros_like(flat)
        self.step_count = torch.zeros((), dtype=torch.float32)
        self.use_fused = hasattr(torch, "_fused_adam_")

    def zero_grad(self) -> None:
        """Zero the gradient buffer in place."""
        self.grad.zero_()

    def clip_grad_norm(self, max_norm: float) -> float:
        """Scale the gradient to L2 norm ``max_norm`` if larger (0: no clip); return the norm."""
        norm = torch.linalg.vector_norm(self.grad).item()
        if max_norm > 0.0 and norm > max_norm:
            self.grad.mul_(max_norm / (norm + 1e-6))
        return norm

    def step(self) -> None:
        """One Adam update of ``flat`` from ``grad``."""
        beta1, beta2 = self.betas
        self.step_count += 1  # the fused kernel reads the step, as torch.optim.Adam does
        if self.use_fused:
            torch._fused_adam_(
                [self.flat],
                [self.grad],
                [self.exp_avg],
                [self.exp_avg_sq],
                [],
                [self.step_count],
                lr=self.lr,
                beta1=beta1,
                beta2=beta2,
                weight_decay=0.0,
                eps=self.eps,
                amsgrad=False,
                maximize=False,
            )
            return
        t = float(self.step_count)
        self.exp_avg.lerp_(self.grad, 1.0 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(self.grad, self.grad, value=1.0 - beta2)
        denom = (self.exp_avg_sq.sqrt() / math.sqrt(1.0 - beta2**t)).add_(self.eps)
        self.flat.addcdiv_(self.exp_avg, denom, value=-self.lr / (1.0 - beta1**t))

    def state_dict(self) -> dict[str, Tensor]:
        """The optimizer state as tensors (for a safetensors checkpoint)."""
        return {
            "exp_avg": self.exp_avg.clone(),
            "exp_avg_sq": self.exp_avg_sq.clone(),
            "step": self.step_count.clone(),
        }

    def load_state_dict(self, state: Mapping[str, Tensor]) -> None:
        """Restore :meth:`state_dict`; the shapes must match."""
        for name, buf in (
            ("exp_avg", self.exp_avg),
            ("exp_avg_sq", self.exp_avg_sq),
            ("step", self.step_count),
        ):
            value = state[name]
            if value.shape != buf.shape:
                raise ValueError(
                    f"optimizer state {name}: shape {tuple(value.shape)} != {tuple(buf.shape)}"
                )
            buf.copy_(value)
