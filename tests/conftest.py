"""Shared factories: tiny scenario configs and simulators made inside the test."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.sim.controllers import PDController, Policy, QuinticController
from lcpipe.sim.world import Simulator


def make_scenario(*overrides: str) -> ScenarioConfig:
    """The paper scenario (config defaults) with dotted overrides."""
    return config.load(ScenarioConfig, None, list(overrides))


def baseline(cfg: ScenarioConfig, name: str = "pd") -> Policy:
    cls = {"pd": PDController, "quintic": QuinticController}[name]
    return cls(cfg.controller, cfg.lane_change.yaw_accel_max_radps2)


@pytest.fixture
def scenario() -> Callable[..., ScenarioConfig]:
    return make_scenario


@pytest.fixture
def simulator() -> Callable[..., Simulator]:
    """Factory: a simulator of a config with no random departures (vehicles placed by hand)."""

    def make(*overrides: str, policy: str = "pd", seed: int = 0) -> Simulator:
        cfg = make_scenario("traffic.departure_interval_s=[1e9, 1e9]", *overrides)
        return Simulator(cfg, seed, baseline(cfg, policy))

    return make


TINY = (
    "run.worlds=4",
    "run.warmup_s=30",
    "run.duration_s=20",
    "lane_change.command_rate_per_s=0.1",
)


@pytest.fixture
def tiny_dataset(tmp_path):
    """Factory: simulate a tiny dataset (4 worlds × 20 s per shard) into ``tmp_path``."""
    from lcpipe.sim.runner import simulate_dataset

    def make(name: str = "tiny", *overrides: str, shards: int = 2, seed: int = 0, **kwargs):
        cfg = make_scenario(*TINY, *overrides)
        out = tmp_path / name
        simulate_dataset(cfg, out, seed=seed, shards=shards, workers=1, **kwargs)
        return out

    return make
