"""A trained checkpoint drives the simulator through the shard runner's policy-factory hook."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from lcpipe.config import ScenarioConfig, load
from lcpipe.rl import ArraySource, LearnedPolicy, train
from lcpipe.rl.policy import checkpoint_policy_factory
from lcpipe.sim.world import Simulator

from .conftest import make_config, synthetic_arrays


def test_checkpoint_policy_drives_the_simulator(tmp_path: Path) -> None:
    train(
        make_config(observation="extended", steps=5),
        ArraySource(synthetic_arrays(dim=10)),
        tmp_path,
    )
    factory = pickle.loads(pickle.dumps(checkpoint_policy_factory(tmp_path)))  # worker-safe
    scenario = load(ScenarioConfig, None, ["run.worlds=4", "lane_change.command_rate_per_s=0.5"])
    rng = np.random.default_rng(0)
    policy = factory(scenario, rng)
    assert isinstance(policy, LearnedPolicy) and policy.name == "learned:paper@5"
    sim = Simulator(scenario, 0, policy)
    actions = []
    for _ in range(300):
        record = sim.step()
        if len(record.agents.get("action_yaw_accel_radps2", ())):
            actions.append(record.agents["action_yaw_accel_radps2"])
    assert actions, "no lane change was commanded"
    assert np.all(np.abs(np.concatenate(actions)) <= scenario.lane_change.yaw_accel_max_radps2)
    noisy = checkpoint_policy_factory(tmp_path, noise=True)(
        load(ScenarioConfig, None, ["behaviour.noise=gaussian", "behaviour.noise_std_radps2=0.1"]),
        rng,
    )
    assert noisy.name.startswith("learned:paper@5+gaussian")
