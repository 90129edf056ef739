"""One online training step without the learner: where the simulator-in-the-loop time goes.

Run by hand:  python benchmarks/bench_online.py [--steps 2000] [--warmup-steps 200] [--policy pd]
Builds the online source exactly as ``lcpipe train --config configs/train/extended_online.toml``
does (scenario configs/paper.toml with the config's online overrides: 8 worlds, 0.05 commands per
vehicle per second, extended observation) and times each part of one step separately, in ms per
step: the simulator step (without the policy), the policy, the MCAP write (with the manifest
counts), the transition pairing, the replay insert and the episode bookkeeping. No gradient
update. ``--policy random`` (default) is the trainer's warm-up policy, uniform random yaw
accelerations, whose agents soon crash (few agent rows per step); ``--policy pd`` stands in for a
trained policy with the PD baseline (lane changes run to the end: about as many agent rows per
step as in a training run).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.online import OnlineSource
from lcpipe.rl.replay import ReplayBuffer
from lcpipe.sim.controllers import PDController, Policy

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("simulator", "policy", "writer", "pairing", "replay insert", "episodes")


class TimedPolicy:
    """A policy that adds the seconds spent in ``act`` to ``seconds``."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.name = policy.name
        self.seconds = 0.0

    def act(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        start = time.perf_counter()
        out = self.policy.act(fields)
        self.seconds += time.perf_counter() - start
        return out


def measure(steps: int, warmup_steps: int, policy: str) -> tuple[dict[str, float], float]:
    """Seconds per step of each part over ``steps`` timed steps, and agent rows per step."""
    cfg = config.load(TrainConfig, ROOT / "configs/train/extended_online.toml", [])
    scenario = config.load(
        ScenarioConfig, ROOT / "configs/paper.toml", cfg.online.scenario_overrides()
    )
    totals = dict.fromkeys(PARTS, 0.0)
    agent_rows = 0
    clock = time.perf_counter
    with (
        tempfile.TemporaryDirectory() as run_dir,
        OnlineSource(scenario, cfg, Path(run_dir)) as src,
    ):
        buffer = ReplayBuffer(cfg.replay_capacity, src.obs_dim, seed=cfg.seed)
        src.policy.current = None  # uniform random actions
        if policy == "pd":
            a_max = scenario.lane_change.yaw_accel_max_radps2
            src.sim.policy = PDController(scenario.controller, a_max)
        timed = src.sim.policy = TimedPolicy(src.sim.policy)
        for i in range(warmup_steps + steps):
            policy_s = timed.seconds
            t0 = clock()
            record = src.sim.step()
            t1 = clock()
            src._log(record, last=False)
            t2 = clock()
            transitions = src._pair(record.agents)
            t3 = clock()
            if len(transitions["action"]):
                buffer.extend(transitions)
            t4 = clock()
            src._finished_episodes(record.agents)
            t5 = clock()
            if i >= warmup_steps:
                act_s = timed.seconds - policy_s
                parts = (t1 - t0 - act_s, act_s, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
                for part, seconds in zip(PARTS, parts, strict=True):
                    totals[part] += seconds
                agent_rows += len(record.agents["final"])
    return {k: v / steps for k, v in totals.items()}, agent_rows / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup-steps", type=int, default=200)
    parser.add_argument("--policy", choices=("random", "pd"), default="random")
    args = parser.parse_args()
    per_step, rows = measure(args.steps, args.warmup_steps, args.policy)
    print(f"8 worlds, {args.policy} policy, {rows:.1f} agent rows per step, {args.steps} steps")
    print(f"{'part':>14} {'ms/step':>8}")
    for part, seconds in per_step.items():
        print(f"{part:>14} {seconds * 1e3:>8.3f}")
    print(f"{'total':>14} {sum(per_step.values()) * 1e3:>8.3f}")


if __name__ == "__main__":
    main()
