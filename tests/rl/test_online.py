"""Online training (simulator in the loop) on a tiny scenario: it learns and leaves a dataset."""

import numpy as np

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.data.dataset import load_manifest
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.metrics import read_metrics
from lcpipe.rl.policy import LearnedPolicy
from lcpipe.rl.run import train_online
from lcpipe.sim.world import Simulator

TINY = ["run.worlds=4", "run.warmup_s=30", "lane_change.command_rate_per_s=0.1"]


class UniformRandom:
    name = "random"

    def __init__(self, a_max, seed):
        self.a_max, self.rng = a_max, np.random.default_rng(seed)

    def act(self, fields):
        return self.rng.uniform(-self.a_max, self.a_max, len(fields["speed_mps"]))


def mean_step_reward(scenario, policy, seed=123, steps=1500):
    """Mean per-step reward r_acce + r_rate + r_time (paper eqs. 3–5) of lane-changing agents
    driven by ``policy``. (Per step, not per episode: a crash ends an episode early, so a policy
    that crashes quickly — the random one drives off the road — has short, cheap episodes.)"""
    sim = Simulator(scenario, seed, policy)
    for _ in range(300):
        sim.step(commands=False)
    rewards = []
    for _ in range(steps):
        rows = sim.step().agents
        act = (rows["kind"] == 0) & ~rows["final"]
        rewards.append((rows["r_acce"] + rows["r_rate"] + rows["r_time"])[act])
    rewards = np.concatenate(rewards)
    assert len(rewards) > 1000
    return float(rewards.mean())


def test_short_online_run_beats_a_random_policy_on_the_same_seeds(tmp_path):
    scenario = config.load(ScenarioConfig, None, TINY)
    cfg = config.load(
        TrainConfig,
        None,
        [
            "observation='extended'",
            "steps=1500",
            "learning_starts=500",
            "checkpoint_interval=1500",
            "exploration.decay_steps=1000",
        ],
    )
    report = train_online(cfg, scenario, tmp_path / "run")
    assert report["steps"] == 1500
    # The run left a dataset of every simulated step behind, and a training log.
    manifest = load_manifest(tmp_path / "run" / "dataset")
    assert len(manifest.shards) == 1 and manifest.shards[0].steps > 1500
    episodes = read_metrics(tmp_path / "run" / "metrics.jsonl", kind="episode")
    assert len(episodes) > 20
    assert "completed in training" in report["best checkpoint"]
    learned = LearnedPolicy.from_checkpoint(tmp_path / "run")
    a_max = scenario.lane_change.yaw_accel_max_radps2
    r_learned = mean_step_reward(scenario, learned)
    r_random = mean_step_reward(scenario, UniformRandom(a_max, 0))
    assert r_learned > 0.5 * r_random  # less than half the random policy's cost per step
