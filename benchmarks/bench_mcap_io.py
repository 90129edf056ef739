"""Shard write and read throughput (run by hand: ``python benchmarks/bench_mcap_io.py``).

Synthetic steps shaped like the simulator's: ``--worlds`` worlds of ``--vehicles`` vehicles each
in one message (default 1000 × 16 = 16,000 vehicles per step), ``--agents-per-world`` of them in a
lane-change episode (rows on ``/agents``), a few events per step. Values are smooth random walks
(like real trajectories), not white noise, so zstd sees realistic data.

Reports writer throughput in vehicle-steps/s (rows on ``/traffic``; the agents and events of the
same steps are written too) and reader throughput in agent rows/s (``read_shard`` of
``/agents``), plus the stock ``mcap`` + ``mcap_protobuf`` reader on the same file for reference.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lcpipe.data import AGENTS, EVENTS, ShardWriter, read_shard


def make_steps(
    n_steps: int, worlds: int, vehicles: int, agents_per_world: int, seed: int = 0
) -> list[tuple[int, float, dict, dict, dict]]:
    rng = np.random.default_rng(seed)
    n = worlds * vehicles
    world = np.repeat(np.arange(worlds, dtype=np.uint32), vehicles)
    vid = np.tile(np.arange(1, vehicles + 1, dtype=np.uint64), worlds) + 1000
    s = rng.uniform(0, 1000, n)
    v = rng.uniform(22, 33, n)
    lane = rng.integers(0, 3, n).astype(np.int32)
    na = worlds * agents_per_world
    agent_rows = rng.choice(n, na, replace=False)
    out = []
    for k in range(n_steps):
        a = rng.normal(0, 0.3, n)
        v = v + 0.1 * a
        s = s + 0.1 * v
        d = lane * 3.75 + 1.875 + rng.normal(0, 0.05, n)
        traffic = {
            "world": world,
            "vehicle_id": vid,
            "lane": lane,
            "target_lane": lane,
            "lc_status": np.zeros(n, np.uint32),
            "s_m": s,
            "d_m": d,
            "x_m": s,
            "y_m": d,
            "yaw_rad": rng.normal(0, 0.01, n),
            "heading_rad": rng.normal(0, 0.01, n),
            "speed_mps": v,
            "accel_mps2": a,
            "yaw_rate_radps": rng.normal(0, 0.01, n),
            "desired_speed_mps": np.full(n, 30.0),
        }
        i = agent_rows
        agents = {f.name: np.zeros(na, f.dtype) for f in AGENTS.columns}
        agents.update(
            world=world[i],
            vehicle_id=vid[i],
            episode_id=np.arange(1, na + 1, dtype=np.uint64) + (k // 50) * na,
            step_index=np.full(na, k % 50, np.uint32),
            final=np.full(na, k % 50 == 49),
            speed_mps=v[i],
            accel_mps2=a[i],
            x_m=s[i],
            y_m=d[i],
            s_m=s[i],
            d_m=d[i],
            heading_rad=rng.normal(0, 0.02, na),
            yaw_rad=rng.normal(0, 0.02, na),
            yaw_rate_radps=rng.normal(0, 0.05, na),
            lane_width_m=np.full(na, 3.75),
            lateral_deviation_m=rng.normal(0, 1, na),
            initial_lateral_deviation_m=np.full(na, 3.75),
            elapsed_s=np.full(na, (k % 50) * 0.1),
            target_lane=lane[i] + 1,
            origin_lane=lane[i],
            action_yaw_accel_radps2=rng.normal(0, 0.1, na),
            r_acce=-np.abs(rng.normal(0, 0.1, na)),
            r_rate=-np.abs(rng.normal(0, 0.05, na)),
            r_time=-np.abs(rng.normal(0, 0.01, na)),
        )
        ne = int(rng.integers(0, 4))
        events = {f.name: np.ones(ne, f.dtype) for f in EVENTS.columns}
        out.append((k, k * 0.1, traffic, agents, events))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--worlds", type=int, default=1000)
    p.add_argument("--vehicles", type=int, default=16)
    p.add_argument("--agents-per-world", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--stock", action="store_true", help="also time the stock mcap reader")
    args = p.parse_args()

    steps = make_steps(args.steps, args.worlds, args.vehicles, args.agents_per_world)
    vehicles = sum(len(s[2]["world"]) for s in steps)
    agent_rows = sum(len(s[3]["world"]) for s in steps)
    print(
        f"{args.steps} steps × {args.worlds} worlds × {args.vehicles} vehicles "
        f"({vehicles / args.steps:.0f} vehicles, {agent_rows / args.steps:.0f} agent rows per step)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            with ShardWriter(path, {"seed": "0"}) as w:
                for s in steps:
                    w.write_step(*s)
            best = min(best, time.perf_counter() - t0)
        size = path.stat().st_size
        print(
            f"write: {vehicles / best / 1e6:.2f} M vehicle-steps/s, "
            f"{args.steps / best:.0f} steps/s "
            f"({best:.2f} s, {size / 1e6:.1f} MB, {size / vehicles:.1f} B/vehicle-step)"
        )

        for topics in (("/agents",), ("/traffic",)):
            best = float("inf")
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                data = read_shard(path, topics=topics)
                best = min(best, time.perf_counter() - t0)
            rows = len(data.columns[topics[0]]["world"])
            print(
                f"read {topics[0]}: {rows / best / 1e6:.2f} M rows/s, "
                f"{args.steps / best:.0f} msgs/s ({best:.2f} s)"
            )

        if args.stock:
            from mcap.reader import make_reader
            from mcap_protobuf.decoder import DecoderFactory

            t0 = time.perf_counter()
            rows = 0
            with open(path, "rb") as f:
                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                for _, _, _, msg in reader.iter_decoded_messages(topics=["/agents"]):
                    cols = {
                        c.name: np.asarray(getattr(msg, c.name), c.dtype) for c in AGENTS.columns
                    }
                    rows += len(cols["world"])
            dt = time.perf_counter() - t0
            print(
                f"stock mcap + mcap_protobuf, /agents, every field to numpy: "
                f"{rows / dt / 1e6:.2f} M rows/s ({dt:.2f} s)"
            )

    # small messages: one world per message, per-message overhead dominates
    steps = make_steps(2000, 1, args.vehicles, args.agents_per_world)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "small.mcap"
        t0 = time.perf_counter()
        with ShardWriter(path, {"seed": "0"}) as w:
            for s in steps:
                w.write_step(*s)
        dt_w = time.perf_counter() - t0
        t0 = time.perf_counter()
        data = read_shard(path, topics=("/agents",))
        dt_r = time.perf_counter() - t0
        print(
            f"1 world × {args.vehicles} vehicles: write {len(steps) / dt_w:.0f} steps/s; "
            f"read /agents {len(steps) / dt_r:.0f} msgs/s "
            f"({len(data.columns['/agents']['world']) / dt_r / 1e6:.2f} M rows/s)"
        )


if __name__ == "__main__":
    main()
