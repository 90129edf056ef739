"""Updates per second of the quadratic-Q trainer (run by hand, not a test).

    python benchmarks/bench_train.py [--config configs/train/paper.toml] [--updates 5000]

Runs the real training loop (``lcpipe.rl.train``, offline source of synthetic transitions, so the
simulator's cost is excluded) at the configured batch size with 1 and 2 torch threads, and
prints updates/s and the projected time for the configured number of steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from lcpipe.config import load
from lcpipe.observation import spec_fields
from lcpipe.rl import ArraySource, TrainConfig, train


def synthetic(n: int, dim: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random transitions with a smooth reward, shaped like the offline loader's output."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, dim)).astype(np.float32)
    action = rng.uniform(-0.5, 0.5, n).astype(np.float32)
    return {
        "obs": obs,
        "action": action,
        "reward": (-np.abs(action) - 0.05 * np.abs(obs[:, 0])).astype(np.float32),
        "next_obs": rng.normal(size=(n, dim)).astype(np.float32),
        "terminated": rng.random(n) < 0.01,
        "truncated": np.zeros(n, bool),
        "episode_id": np.arange(n) // 100,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=Path("configs/train/paper.toml"))
    ap.add_argument("--updates", type=int, default=5000)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batch-size", type=int, nargs="+", default=None)
    args = ap.parse_args()
    base = load(TrainConfig, args.config if args.config.exists() else None)
    dim = len(spec_fields(base.observation))
    source = ArraySource(synthetic(100_000, dim))
    sizes = args.batch_size or [base.batch_size]
    print(f"config {args.config} (obs {base.observation}, {dim} dims), {args.updates} updates")
    for bs in sizes:
        for threads in args.threads:
            cfg = dataclasses.replace(
                base,
                steps=args.updates,
                threads=threads,
                batch_size=bs,
                replay_capacity=100_000,
                checkpoint_interval=10**9,
            )
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                res = train(cfg, source, Path(tmp) / "run")
                wall = time.perf_counter() - t0
            per = wall / args.updates
            print(
                f"batch {bs:4d}  threads {threads}: {args.updates / wall:8.0f} updates/s "
                f"({per * 1e3:.3f} ms/update incl. set-up; loop {res.updates_per_s:8.0f}/s) "
                f"-> {base.steps} steps in {base.steps / res.updates_per_s:.1f} s"
            )


if __name__ == "__main__":
    main()
