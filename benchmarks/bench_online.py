"""One online training step without the learner: where the simulator-in-the-loop time goes.

Run by hand:  python benchmarks/bench_online.py [--steps 2000] [--warmup-steps 200]
Builds the online source exactly as ``lcpipe train --config configs/train/extended_online.toml``
does (scenario configs/paper.toml with the config's online overrides: 8 worlds, 0.05 commands per
vehicle per second, extended observation), drives every agent with uniform random yaw
accelerations (the trainer's warm-up policy; no gradient update) and times each part of one step
separately, in ms per step: the simulator step, the MCAP write (with the manifest counts), the
transition pairing, the replay insert and the episode bookkeeping.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.online import OnlineSource
from lcpipe.rl.replay import ReplayBuffer

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("simulator", "writer", "pairing", "replay insert", "episodes")


def measure(steps: int, warmup_steps: int) -> tuple[dict[str, float], float]:
    """Seconds per part over ``steps`` timed steps, and the mean agent rows per step."""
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
        for i in range(warmup_steps + steps):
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
                for part, dt in zip(
                    PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True
                ):
                    totals[part] += dt
                agent_rows += len(record.agents["final"])
    return {k: v / steps for k, v in totals.items()}, agent_rows / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup-steps", type=int, default=200)
    args = parser.parse_args()
    per_step, rows = measure(args.steps, args.warmup_steps)
    print(f"8 worlds, {rows:.1f} agent rows per step, {args.steps} steps")
    print(f"{'part':>14} {'ms/step':>8}")
    for part, seconds in per_step.items():
        print(f"{part:>14} {seconds * 1e3:>8.3f}")
    print(f"{'total':>14} {sum(per_step.values()) * 1e3:>8.3f}")


if __name__ == "__main__":
    main()
