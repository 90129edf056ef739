"""Online training wall time, simulator in the same process vs in the actor process.

Run by hand:  python benchmarks/bench_online_train.py [--steps 8000] [--config FILE]

Trains ``configs/train/extended_online.toml`` (8 worlds, batch 256, every step logged to MCAP)
for ``--steps`` steps twice, side by side in one invocation: ``online.actor_process=false``
(simulator, log, pairing and update in turn, one process) and ``=true`` (the simulator in a
second process, :mod:`lcpipe.rl.actor`). Prints the wall time of each run (start-up and warm-up
included), its training steps per second (the loop only, from the trainer) and the projected
time of the configured 40,000 steps. Needs two free cores for the actor mode to gain.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.run import train_online

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs/train/extended_online.toml")
    ap.add_argument("--steps", type=int, default=8000)
    args = ap.parse_args()
    base = config.load(TrainConfig, args.config)
    scenario = config.load(
        ScenarioConfig, ROOT / "configs/paper.toml", base.online.scenario_overrides()
    )
    print(f"{args.config.name}: {args.steps} steps, {scenario.run.worlds} worlds")
    for actor in (False, True):
        cfg = config.load(
            TrainConfig,
            args.config,
            [f"steps={args.steps}", f"online.actor_process={str(actor).lower()}"],
        )
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            report = train_online(cfg, scenario, Path(tmp) / "run")
            wall = time.perf_counter() - t0
        rate = report["updates per s"]
        print(
            f"actor_process={actor!s:5}: {wall:6.1f} s wall, {rate:6.1f} steps/s "
            f"({1e3 / rate:.2f} ms/step) -> {base.steps} steps in {base.steps / rate:.0f} s "
            f"(+ start-up {wall - args.steps / rate:.1f} s)"
        )


if __name__ == "__main__":
    main()
