"""A small golden shard per format version: today's reader must read it, today's writer must
produce the same records. Regenerate (only with a format version bump!) with
``python -m tests.data.test_golden``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from lcpipe.data import AGENTS, EVENTS, TOPICS, TRAFFIC, EventKind, ShardWriter, read_shard

from .conftest import expected_columns

GOLDEN = Path(__file__).parent / "golden" / "format_v1.mcap"
METADATA = {"config_hash": "0" * 64, "config_json": "{}", "seed": "1", "shard_index": "0",
            "behaviour_policy": "golden", "lcpipe_version": "0.1.0"}  # fmt: skip


def golden_steps():
    """Three steps of exactly representable values touching every field type and sign."""
    steps = []
    for k in range(3):
        n = k + 1
        i = np.arange(n)
        traffic = {f.name: np.zeros(n, f.dtype) for f in TRAFFIC.columns}
        traffic |= {
            "world": i % 2,
            "vehicle_id": 1000 + i * 300,
            "lane": i - 1,
            "target_lane": i,
            "lc_status": i % 4,
            "s_m": 10.0 * k + 0.25 * i,
            "d_m": 1.875 + 3.75 * i,
            "x_m": -5.5 + i,
            "y_m": 0.5 * i,
            "speed_mps": 30.0 - i,
            "desired_speed_mps": np.full(n, 27.75),
        }
        agents: dict = {}
        if k:
            agents = {f.name: np.zeros(k, f.dtype) for f in AGENTS.columns}
            agents |= {
                "world": np.zeros(k, np.uint32),
                "vehicle_id": np.full(k, 2**40 + 7),
                "episode_id": np.arange(1, k + 1),
                "step_index": np.arange(k),
                "final": np.arange(k) == 1,
                "speed_mps": np.full(k, 29.5),
                "lateral_deviation_m": np.full(k, -3.75),
                "target_lane": np.full(k, 2),
                "origin_lane": np.full(k, 1),
                "action_yaw_accel_radps2": np.full(k, -0.125),
                "r_acce": np.full(k, -0.125),
                "terminated": np.arange(k) == 1,
            }
        events: dict = {}
        if k == 1:
            events = {f.name: np.zeros(1, f.dtype) for f in EVENTS.columns}
            events |= {"kind": [int(EventKind.GAP_ACCEPTED)], "episode_id": [1], "lane_to": [2]}
        steps.append((k, k * 0.1, traffic, agents, events))
    return steps


def _write(path: Path) -> Path:
    with ShardWriter(path, METADATA, chunk_size=256) as w:
        for s in golden_steps():
            w.write_step(*s)
    return path


def _records(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
        metadata = [(m.name, m.metadata) for m in reader.iter_metadata()]
        summary = reader.get_summary()
        assert summary is not None
        schemas = sorted((s.name, s.encoding, s.data) for s in summary.schemas.values())
    return messages, metadata, schemas


def test_reader_reads_the_golden_shard():
    data = read_shard(GOLDEN, topics=TOPICS)
    assert data.complete and data.metadata["format_version"] == "1"
    for topic in TOPICS:
        want = expected_columns(golden_steps(), topic)
        for name, values in want.items():
            assert np.array_equal(data.columns[topic][name], values), (topic, name)


def test_writer_reproduces_the_golden_records(tmp_path):
    assert _records(_write(tmp_path / "now.mcap")) == _records(GOLDEN)


if __name__ == "__main__":
    _write(GOLDEN)
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size} bytes)")
