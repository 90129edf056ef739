"""Tiny simulated datasets shared by the dataset-command tests (made once per test module)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from lcpipe.data import TOPICS, ShardWriter, add_shard, load_manifest, read_shard
from tests.conftest import TINY, make_scenario


def simulate(out: Path, *overrides: str, shards: int = 2, seed: int = 0) -> Path:
    """A tiny dataset (4 worlds x 20 s per shard) made by the simulator."""
    from lcpipe.sim.runner import simulate_dataset

    simulate_dataset(make_scenario(*TINY, *overrides), out, seed=seed, shards=shards, workers=1)
    return out


def copy(src: Path, dst: Path) -> Path:
    """A private copy of a dataset to damage or change."""
    shutil.copytree(src, dst)
    return dst


def per_step(path: Path) -> tuple[dict[str, str], list[tuple]]:
    """The shard's metadata and its steps as ``write_step`` arguments."""
    data = read_shard(path, TOPICS)
    steps = np.unique(np.concatenate([data.columns[t]["step"] for t in TOPICS]))
    traffic = data.columns["/traffic"]
    times = dict(zip(traffic["step"].tolist(), traffic["time_s"].tolist(), strict=True))
    out = []
    for k in steps.tolist():
        rows = []
        for t, spec in TOPICS.items():
            cols = data.columns[t]
            mask = cols["step"] == k
            rows.append({f.name: cols[f.name][mask] for f in spec.columns})
        out.append((k, times.get(k, k * 0.1), *rows))
    return data.metadata, out


def rechunk(folder: Path, chunk_size: int = 8192) -> Path:
    """Rewrite every shard of a dataset with small chunks (so a cut loses a few steps, not a
    whole topic) and re-record it; the manifest keeps the simulator's stats."""
    manifest = load_manifest(folder)
    for entry in manifest.shards:
        path = folder / entry.file
        metadata, steps = per_step(path)
        path.unlink()
        with ShardWriter(path, metadata, chunk_size=chunk_size) as w:
            for step in steps:
                w.write_step(*step)
        add_shard(folder, path, entry.seed, entry.shard_index, counts=entry.stats)
    return folder
