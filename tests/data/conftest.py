"""Factories for the data-format tests: random step arrays and small shards in ``tmp_path``."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from lcpipe.data import AGENTS, EVENTS, TRAFFIC, MessageSpec, ShardWriter

Step = tuple[int, float, dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]

CONFIG_JSON = json.dumps({"road": {"n_lanes": 3}, "seed": 7}, sort_keys=True)
CONFIG_HASH = hashlib.sha256(CONFIG_JSON.encode()).hexdigest()


def random_columns(spec: MessageSpec, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random values over each field's whole range: negative sint32, huge uint64, NaN-free."""
    out: dict[str, np.ndarray] = {}
    for f in spec.columns:
        t = f.proto_type
        if t == "uint32":
            out[f.name] = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
        elif t == "uint64":
            big = rng.integers(0, 2**63, n, dtype=np.uint64) * np.uint64(2)
            out[f.name] = big >> rng.integers(0, 64, n).astype(np.uint64)
        elif t == "sint32":
            out[f.name] = rng.integers(-(2**31), 2**31, n).astype(np.int32)
        elif t == "bool":
            out[f.name] = rng.random(n) < 0.3
        else:
            out[f.name] = (rng.normal(size=n) * 10.0 ** rng.integers(-3, 4, n)).astype(f.dtype)
    return out


def make_steps(n_steps: int = 30, max_rows: int = 40, seed: int = 0) -> list[Step]:
    """Steps with varying row counts per topic, including steps with no agents or events."""
    rng = np.random.default_rng(seed)
    steps: list[Step] = []
    for k in range(n_steps):
        n_traffic = int(rng.integers(0, max_rows))
        n_agents = int(rng.integers(0, max_rows // 2)) if k % 4 else 0
        n_events = int(rng.integers(0, 4)) if k % 3 else 0
        events = random_columns(EVENTS, n_events, rng) if n_events else {}
        steps.append(
            (
                k,
                round(k * 0.1, 10),
                random_columns(TRAFFIC, n_traffic, rng),
                random_columns(AGENTS, n_agents, rng),
                events,
            )
        )
    return steps


def expected_columns(steps: list[Step], topic: str) -> dict[str, np.ndarray]:
    """What a reader should return for ``topic`` given the written steps."""
    index = {"/traffic": 2, "/agents": 3, "/events": 4}[topic]
    spec = {"/traffic": TRAFFIC, "/agents": AGENTS, "/events": EVENTS}[topic]
    out = {}
    for f in spec.columns:
        parts = [np.asarray(s[index].get(f.name, np.empty(0, f.dtype)), f.dtype) for s in steps]
        out[f.name] = np.concatenate(parts) if parts else np.empty(0, f.dtype)
    counts = [len(s[index][spec.columns[0].name]) if s[index] else 0 for s in steps]
    out["step"] = np.repeat(np.array([s[0] for s in steps], np.uint64), counts)
    out["time_s"] = np.repeat(np.array([s[1] for s in steps], np.float64), counts)
    return out


def shard_metadata(seed: int = 7, shard_index: int = 0) -> dict[str, str]:
    return {
        "config_json": CONFIG_JSON,
        "config_hash": CONFIG_HASH,
        "seed": str(seed),
        "shard_index": str(shard_index),
        "behaviour_policy": "pd+noise",
    }


def write_steps(path: Path, steps: list[Step], chunk_size: int = 1 << 20, **meta: int) -> Path:
    with ShardWriter(path, shard_metadata(**meta), chunk_size=chunk_size) as w:
        for s in steps:
            w.write_step(*s)
    return path


@pytest.fixture
def steps() -> list[Step]:
    return make_steps()


@pytest.fixture
def shard_factory(tmp_path: Path) -> Callable[..., Path]:
    """``shard_factory(name, steps=None, chunk_size=..., seed=..., shard_index=...)``."""

    def make(
        name: str = "shard-00000.mcap",
        steps: list[Step] | None = None,
        chunk_size: int = 1 << 20,
        **meta: int,
    ) -> Path:
        return write_steps(tmp_path / name, steps or make_steps(), chunk_size, **meta)

    return make
