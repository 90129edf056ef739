"""``lcpipe simulate`` throughput with every step logged: one process, the paper scenario.

Run by hand:  python benchmarks/bench_simulate.py [--worlds 64,256,1000] [--steps 300]
For each world count: a 60 s warm-up, then ``--steps`` steps of the shard loop of
``lcpipe.sim.runner.run_shard`` (PD baseline, 0.05 commands/vehicle/s), timing the simulator
step and the MCAP write of that step separately in the same loop. Prints vehicle-steps/s of the
simulator alone, of the writer alone, of both together (what ``lcpipe simulate`` does per core),
and the bytes per vehicle-step of the file.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.data.writer import ShardWriter
from lcpipe.sim.runner import ShardTask, baseline_policy, shard_generators, shard_metadata
from lcpipe.sim.world import Simulator


def measure(worlds: int, steps: int) -> tuple[float, float, float, float]:
    cfg = config.load(
        ScenarioConfig, None, [f"run.worlds={worlds}", "lane_change.command_rate_per_s=0.05"]
    )
    seed, rng = shard_generators(0, 0)
    sim = Simulator(cfg, seed, baseline_policy(cfg, rng))
    for _ in range(600):
        sim.step(commands=False)
    sim_s = write_s = 0.0
    vehicle_steps = 0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "shard.mcap"
        with ShardWriter(path, shard_metadata(ShardTask(cfg, 0, 0, path, "pd"))) as writer:
            for i in range(steps):
                t0 = time.perf_counter()
                rec = sim.step(close=i == steps - 1)
                t1 = time.perf_counter()
                writer.write_step(rec.step, rec.time_s, rec.traffic, rec.agents, rec.events)
                write_s += time.perf_counter() - t1
                sim_s += t1 - t0
                vehicle_steps += len(rec.traffic["s_m"])
        size = path.stat().st_size
    n = vehicle_steps
    return n / sim_s, n / write_s, n / (sim_s + write_s), size / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--worlds", default="64,256,1000")
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    print(f"{'worlds':>6} {'simulator':>12} {'writer':>12} {'simulate':>12} {'bytes/veh-step':>15}"
          "   (vehicle-steps/s)")  # fmt: skip
    for worlds in (int(w) for w in args.worlds.split(",")):
        sim, write, both, size = measure(worlds, args.steps)
        print(f"{worlds:>6} {sim:>12,.0f} {write:>12,.0f} {both:>12,.0f} {size:>15.1f}")


if __name__ == "__main__":
    main()
