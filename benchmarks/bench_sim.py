"""Simulator throughput on the paper scenario: vehicle-steps per second, one process, one thread.

Run by hand:  python benchmarks/bench_sim.py [--steps 1500] [--worlds 1,16,64,256,1000,2000]
Simulation only (no logging); lane changes by the PD baseline at 0.05 commands/vehicle/s after a
60 s warm-up. Prints one line per world count; the ratio column compares to one world.
"""

from __future__ import annotations

import argparse
import time

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.sim.controllers import PDController
from lcpipe.sim.world import Simulator


def measure(worlds: int, steps: int, seed: int = 0) -> tuple[float, float]:
    cfg = config.load(
        ScenarioConfig, None, [f"run.worlds={worlds}", "lane_change.command_rate_per_s=0.05"]
    )
    sim = Simulator(
        cfg,
        seed,
        PDController(cfg.controller, cfg.lane_change.yaw_accel_max_radps2),
    )
    for _ in range(600):
        sim.step(commands=False)
    vehicle_steps = 0
    start = time.perf_counter()
    for _ in range(steps):
        vehicle_steps += len(sim.step().traffic["s_m"])
    wall = time.perf_counter() - start
    return vehicle_steps / wall, vehicle_steps / steps / worlds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--worlds", default="1,16,64,256,1000,2000")
    args = parser.parse_args()
    base = None
    print(f"{'worlds':>7} {'veh/world':>9} {'vehicle-steps/s':>16} {'vs 1 world':>10}")
    for worlds in (int(w) for w in args.worlds.split(",")):
        rate, per_world = measure(worlds, args.steps)
        base = base or rate
        print(f"{worlds:>7} {per_world:>9.1f} {rate:>16,.0f} {rate / base:>9.1f}x")


if __name__ == "__main__":
    main()
