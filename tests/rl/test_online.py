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


def mean_episode_return(scenario, policy, seed=123, steps=1500):
    """Mean R (paper eq. 6) of the lane changes that ended, driven by ``policy``."""
    sim = Simulator(scenario, seed, policy)
    for _ in range(300):
        sim.step(commands=False)
    sums, returns = {}, []
    for _ in range(steps):
        rows = sim.step().agents
        for i, ep in enumerate(rows["episode_id"].tolist()):
            if rows["kind"][i] != 0:
                continue
            if rows["final"][i]:
                returns.append(sums.pop(ep, 0.0))
            else:
                r = rows["r_acce"][i] + rows["r_rate"][i] + rows["r_time"][i]
                sums[ep] = sums.get(ep, 0.0) + r
    assert len(returns) > 20
    return float(np.mean(returns))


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
    learned = LearnedPolicy.from_checkpoint(tmp_path / "run")
    a_max = scenario.lane_change.yaw_accel_max_radps2
    r_learned = mean_episode_return(scenario, learned)
    r_random = mean_episode_return(scenario, UniformRandom(a_max, 0))
    assert r_learned > r_random
