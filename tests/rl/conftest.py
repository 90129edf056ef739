"""Factories for the learning tests: tiny configs, synthetic datasets and a toy problem."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch

from lcpipe.config import apply_overrides, parse, to_dict
from lcpipe.rl.config import TrainConfig


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def make_config(**overrides: Any) -> TrainConfig:
    """A small, fast TrainConfig; ``overrides`` are dotted keys (``optim__lr`` → ``optim.lr``)."""
    base = {
        "steps": 50,
        "batch_size": 32,
        "replay_capacity": 10_000,
        "learning_starts": 0,
        "log_interval": 10,
        "checkpoint_interval": 25,
        "network": {"hidden_ac": 16, "hidden_b": 16},
    }
    sets = [f"{k.replace('__', '.')}={_toml(v)}" for k, v in overrides.items()]
    return parse(TrainConfig, apply_overrides(base, sets), "<test>")


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def synthetic_arrays(n: int = 2_000, dim: int = 8, seed: int = 0, episode_len: int = 20) -> dict:
    """Transitions shaped like the offline loader's output, in episode order."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, dim)).astype(np.float32)
    next_obs = np.roll(obs, -1, axis=0)
    action = rng.uniform(-0.5, 0.5, n).astype(np.float32)
    episode_id = np.arange(n) // episode_len
    last = np.r_[episode_id[1:] != episode_id[:-1], True]
    return {
        "obs": obs,
        "action": action,
        "reward": (-np.abs(action) - 0.05 * np.abs(obs[:, 0])).astype(np.float32),
        "next_obs": next_obs,
        "terminated": last & (episode_id % 2 == 0),
        "truncated": last & (episode_id % 2 == 1),
        "episode_id": episode_id,
    }


def toy_target(obs: np.ndarray) -> np.ndarray:
    """The optimal action of the toy problem: f(s) = 0.3·tanh(s0 − s1) [rad/s^2]."""
    return 0.3 * np.tanh(obs[:, 0] - obs[:, 1])


def toy_arrays(n: int = 4_000, dim: int = 8, seed: int = 0) -> dict:
    """One-step problem with reward −(a − f(s))², every transition terminal (γ irrelevant)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, dim)).astype(np.float32)
    action = rng.uniform(-0.5, 0.5, n).astype(np.float32)
    reward = -((action - toy_target(obs)) ** 2)
    return {
        "obs": obs,
        "action": action,
        "reward": reward.astype(np.float32),
        "next_obs": obs.copy(),
        "terminated": np.ones(n, bool),
        "truncated": np.zeros(n, bool),
        "episode_id": np.arange(n),
    }


@pytest.fixture
def config_factory() -> Callable[..., TrainConfig]:
    return make_config


@pytest.fixture
def arrays_factory() -> Callable[..., dict]:
    return synthetic_arrays


def replace(cfg: TrainConfig, **changes: Any) -> TrainConfig:
    """dataclasses.replace that round-trips through validation."""
    return parse(TrainConfig, to_dict(dataclasses.replace(cfg, **changes)), "<test>")
