"""How far the learned values are from what the logged episodes actually earned.

Offline Q-learning overestimates values of actions the data never took (extrapolation error,
Fujimoto et al. 2019). :func:`overestimation_report` compares the model's predictions on logged
data with the discounted Monte-Carlo returns of the logged episodes:

* Q(s_t, a_t) for every logged transition against G_t = Σ_k γ^k r_{t+k} (to the episode's end);
* C(s_0) = max_a Q(s_0, a) at each episode's first state against G_0 (the greedy value is an
  upper estimate of the behaviour policy's return when the learned policy is better, so a large
  positive gap here is expected only in proportion to the improvement).

Episodes must be contiguous runs of equal ``episode_id`` in time order (the replay loader's order).
A truncated episode's return lacks its tail, so by default only episodes that ended in a terminal
transition are scored.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from lcpipe.errors import DataFormatError
from lcpipe.rl.qnet import QNetwork

_CHUNK = 65_536


def episode_bounds(episode_id: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of each contiguous episode; refuses interleaved ids."""
    ids = np.asarray(episode_id)
    if ids.ndim != 1:
        raise DataFormatError(f"episode_id has shape {ids.shape}, expected (n,)")
    if len(ids) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    change = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(ids)]))
    if len(starts) != len(np.unique(ids)):
        raise DataFormatError(
            "episode_id: episodes are not contiguous (an id appears in more than one run); "
            "order the transitions by episode, then time"
        )
    return starts, ends


def discounted_returns(reward: np.ndarray, episode_id: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_t + γ G_{t+1} within each episode, 0 after its last transition (float64)."""
    r = np.asarray(reward, dtype=np.float64)
    starts, ends = episode_bounds(episode_id)
    g = np.zeros_like(r)
    for s, e in zip(starts, ends, strict=True):
        acc = 0.0
        for t in range(e - 1, s - 1, -1):
            acc = r[t] + gamma * acc
            g[t] = acc
    return g


def _predict(model: QNetwork, obs: np.ndarray, action: np.ndarray | None) -> tuple[np.ndarray, ...]:
    qs, cs = [], []
    with torch.inference_mode():
        for i in range(0, len(obs), _CHUNK):
            o = torch.as_tensor(obs[i : i + _CHUNK], dtype=torch.float32)
            h = model.heads(o)
            cs.append(h.C.double().numpy())
            if action is not None:
                a = torch.as_tensor(action[i : i + _CHUNK], dtype=torch.float32)
                qs.append((h.A * (h.B - a).square() + h.C).double().numpy())
    c = np.concatenate(cs) if cs else np.zeros(0)
    q = np.concatenate(qs) if qs else np.zeros(0)
    return q, c


def overestimation_report(
    model: QNetwork,
    arrays: Mapping[str, np.ndarray],
    gamma: float,
    *,
    include_truncated: bool = False,
) -> dict[str, Any]:
    """Predicted Q(s,a) and C(s0) against discounted Monte-Carlo returns of logged episodes.

    ``arrays`` holds ``obs``, ``action``, ``reward``, ``terminated``, ``truncated`` and
    ``episode_id`` (the offline loader's output). Returns means and biases (prediction − return;
    positive = overestimation) plus how many episodes were scored and excluded.
    """
    for key in ("obs", "action", "reward", "terminated", "episode_id"):
        if key not in arrays:
            raise DataFormatError(f"overestimation report: missing array {key!r}")
    starts, ends = episode_bounds(arrays["episode_id"])
    terminated = np.asarray(arrays["terminated"], dtype=bool)
    keep = np.ones(len(starts), bool) if include_truncated else terminated[ends - 1]
    g = discounted_returns(arrays["reward"], arrays["episode_id"], gamma)
    rows = (
        np.concatenate([np.arange(s, e) for s, e in zip(starts[keep], ends[keep], strict=True)])
        if keep.any()
        else np.zeros(0, np.int64)
    )
    obs = np.asarray(arrays["obs"], dtype=np.float32)
    action = np.asarray(arrays["action"], dtype=np.float32)
    q, _ = _predict(model, obs[rows], action[rows])
    _, c0 = _predict(model, obs[starts[keep]], None)
    g_rows, g0 = g[rows], g[starts[keep]]

    def mean(x: np.ndarray) -> float:
        return float(x.mean()) if len(x) else float("nan")

    return {
        "gamma": gamma,
        "episodes": int(keep.sum()),
        "episodes_excluded": int((~keep).sum()),
        "transitions": len(rows),
        "mean_q": mean(q),
        "mean_return": mean(g_rows),
        "q_bias": mean(q - g_rows),
        "q_abs_error": mean(np.abs(q - g_rows)),
        "mean_c0": mean(c0),
        "mean_return0": mean(g0),
        "c0_bias": mean(c0 - g0),
    }
