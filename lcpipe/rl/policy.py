"""Policies built on a :class:`~lcpipe.rl.qnet.QNetwork`: greedy B(s), with or without noise.

* :class:`ExplorationPolicy` is what the trainer hands an online source: observations (n, d) in,
  ``clip(B(s) + N(0, σ(step)²), ±a_max)`` out, with σ falling linearly over the configured steps.
* :class:`LearnedPolicy` is the trained controller for the simulator and evaluation: raw
  per-agent field arrays in (``lcpipe.observation.AGENT_STATE_FIELDS``), greedy yaw accelerations
  out, the observation built with the checkpoint's spec.
* :func:`checkpoint_policy_factory` makes a picklable ``(scenario, rng) -> policy`` factory of a
  checkpoint for the simulator's shard runner (``lcpipe.sim.runner.PolicyFactory``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import torch

from lcpipe.config import ScenarioConfig
from lcpipe.observation import build_observation, spec_fields
from lcpipe.rl.checkpoint import load_checkpoint
from lcpipe.rl.config import ExplorationConfig
from lcpipe.rl.gradients import NetArrays, greedy_actions
from lcpipe.rl.qnet import QNetwork
from lcpipe.sim.controllers import Policy as SimPolicy
from lcpipe.sim.controllers import make_policy


def linear_schedule(start: float, end: float, duration: int, step: int) -> float:
    """``start`` at step 0, ``end`` from ``duration`` on, linear in between (CleanRL's schedule)."""
    frac = min(max(step, 0) / duration, 1.0)
    return start + frac * (end - start)


class ExplorationPolicy:
    """Greedy action plus decaying Gaussian noise, clipped to the action bound."""

    def __init__(self, net: NetArrays, cfg: ExplorationConfig, seed: int = 0) -> None:
        self.net = net  # the trainer's model, as numpy views (its greedy action in numpy)
        self.a_max = net.model.a_max_cfg
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.step = 0

    @property
    def std(self) -> float:
        """The current noise std [rad/s^2]."""
        if self.cfg.kind == "none":
            return 0.0
        c = self.cfg
        return linear_schedule(c.std_start_radps2, c.std_end_radps2, c.decay_steps, self.step)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Yaw accelerations (n,) float64 [rad/s^2] for observations (n, d)."""
        b = greedy_actions(self.net, np.asarray(obs, dtype=np.float32)).astype(np.float64)
        std = self.std
        if std > 0.0:
            b = b + self.rng.normal(0.0, std, size=b.shape)
        return np.clip(b, -self.a_max, self.a_max)


class LearnedPolicy:
    """A trained quadratic-Q controller: raw agent fields in, greedy yaw accelerations out.

    Fits the simulator's controller interface (``lcpipe.sim.controllers.Policy``: a ``name`` and
    ``act(fields)``), so it drives data collection and evaluation like the baselines do.
    """

    def __init__(self, model: QNetwork, spec: str, name: str = "learned") -> None:
        if len(spec_fields(spec)) != model.obs_dim:
            raise ValueError(
                f"observation spec {spec!r} has {len(spec_fields(spec))} fields, "
                f"the model takes {model.obs_dim}"
            )
        self.model = model.eval()
        self.spec = spec
        self.name = name

    @classmethod
    def from_checkpoint(cls, path: Path | str) -> LearnedPolicy:
        """Load a checkpoint (a step folder, or a folder with a ``last`` pointer)."""
        ckpt = load_checkpoint(Path(path))
        return cls(
            ckpt.model, ckpt.config.observation, name=f"learned:{ckpt.config.name}@{ckpt.step}"
        )

    def act(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        """Greedy yaw accelerations B(s) (n,) float64 [rad/s^2] for a batch of agents' fields."""
        obs = build_observation(fields, self.spec)
        with torch.inference_mode():
            return self.model.greedy(torch.from_numpy(obs)).double().numpy()


def checkpoint_policy(
    path: Path, cfg: ScenarioConfig, rng: np.random.Generator, *, noise: bool = False
) -> SimPolicy:
    """The checkpoint's greedy policy for a shard; with ``noise``, wrapped in the scenario's
    behaviour noise (``cfg.behaviour``) for data collection. Sets one torch thread per process
    (shards run in worker processes; more threads would oversubscribe the cores)."""
    torch.set_num_threads(1)
    policy = LearnedPolicy.from_checkpoint(path)
    if not noise:
        return policy
    return make_policy(
        cfg.behaviour,
        cfg.controller,
        cfg.lane_change.yaw_accel_max_radps2,
        rng,
        cfg.run.dt_s,
        learned=policy,
    )


def checkpoint_policy_factory(
    path: Path | str, *, noise: bool = False
) -> Callable[[ScenarioConfig, np.random.Generator], SimPolicy]:
    """A picklable policy factory (``functools.partial``) loading ``path`` in each shard."""
    return functools.partial(checkpoint_policy, Path(path), noise=noise)
