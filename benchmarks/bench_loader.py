"""Offline replay loader throughput: transitions/s from MCAP shards into training tensors.

Run by hand:  python benchmarks/bench_loader.py [--worlds 256] [--duration-s 120]
Makes a dataset of the paper scenario (PD + noise, 0.05 commands/vehicle/s) in a temporary
folder, then times ``load_transitions`` (read /agents through the chunk index, rebuild
(s, a, r, s', terminated, truncated) with the extended spec) plus the copy into torch tensors.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from lcpipe import config
from lcpipe.config import RewardConfig, ScenarioConfig
from lcpipe.data.transitions import load_transitions
from lcpipe.sim.runner import simulate_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--worlds", type=int, default=256)
    parser.add_argument("--duration-s", type=float, default=120.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cfg = config.load(
        ScenarioConfig,
        None,
        [
            f"run.worlds={args.worlds}",
            f"run.duration_s={args.duration_s}",
            "lane_change.command_rate_per_s=0.05",
            "behaviour.noise='gaussian'",
            "behaviour.noise_std_radps2=0.1",
        ],
    )
    with tempfile.TemporaryDirectory() as tmp:
        dataset = Path(tmp) / "bench"
        simulate_dataset(cfg, dataset, shards=2, workers=2)
        best = float("inf")
        for _ in range(args.repeats):
            start = time.perf_counter()
            splits, _ = load_transitions([dataset], "extended", RewardConfig())
            tensors = {k: torch.from_numpy(v) for k, v in splits["train"].items()}
            best = min(best, time.perf_counter() - start)
        n = sum(len(s["action"]) for s in splits.values())
        print(f"{n:,} transitions in {best:.3f} s: {n / best:,.0f} transitions/s "
              f"(train split {len(tensors['action']):,})")  # fmt: skip


if __name__ == "__main__":
    main()
