"""Shared factories: tiny scenario configs and simulators made inside the test."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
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
        return Simulator(cfg, np.random.default_rng(seed), baseline(cfg, policy))

    return make
