"""What a dataset holds (``lcpipe dataset info``) and how two datasets' configs differ.

:func:`dataset_info` returns a plain dict (JSON-serializable): identity (name, version, dataset
id, format version, lcpipe version, created, derived from), the behaviour policy and seeds, the
split, sizes, steps and simulated time, vehicles, episodes and lane changes by outcome, recovered
shards and partial episodes, the configs (one, or several in a merged dataset) with their key
scenario values. Counts come from the manifest; with ``read_shards`` (the default) the shards'
``/traffic`` and ``/agents`` are read as well for what the manifest does not hold: distinct
vehicles, and lane-change outcomes of shards without simulator stats.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lcpipe.config import flatten_dotted

from .dataset import Manifest, load_manifest
from .episodes import OUTCOMES, episode_table, lane_change_counts
from .merge import split_counts
from .reader import read_shard

#: Scenario values ``info`` shows (dotted config keys), when the config has them.
KEY_VALUES: tuple[str, ...] = (
    "run.dt_s",
    "run.worlds",
    "run.warmup_s",
    "run.duration_s",
    "road.n_lanes",
    "road.length_m",
    "road.lane_width_m",
    "road.curves",
    "traffic.departure_interval_s",
    "traffic.desired_speed_kmh",
    "lane_change.decision",
    "lane_change.command_rate_per_s",
    "lane_change.max_duration_s",
    "behaviour.policy",
    "behaviour.noise",
    "behaviour.noise_std_radps2",
    "reward.w_acce",
    "reward.w_rate",
    "reward.w_time",
)


_MISSING = "<absent>"


def config_diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[tuple[str, Any, Any]]:
    """(dotted key, value in a, value in b) of every key whose value differs, sorted by key;
    a key only one side has shows ``"<absent>"`` on the other."""
    fa, fb = flatten_dotted(a), flatten_dotted(b)
    return [
        (k, fa.get(k, _MISSING), fb.get(k, _MISSING))
        for k in sorted(set(fa) | set(fb))
        if fa.get(k, _MISSING) != fb.get(k, _MISSING)
    ]


def key_values(config: Mapping[str, Any]) -> dict[str, Any]:
    """The :data:`KEY_VALUES` of a config that it has."""
    flat = flatten_dotted(config)
    return {k: flat[k] for k in KEY_VALUES if k in flat}


def dataset_info(path: str | os.PathLike[str], *, read_shards: bool = True) -> dict[str, Any]:
    """Everything ``lcpipe dataset info`` shows (see the module docstring)."""
    folder = Path(path)
    m = load_manifest(folder)
    totals = m.totals()
    dt = float(flatten_dotted(m.config).get("run.dt_s", 0.1))
    worlds = int(flatten_dotted(m.config).get("run.worlds", 1))
    lane_changes = dict.fromkeys((*OUTCOMES, "partial"), 0)
    from_rows = 0
    vehicles: int | None = 0 if read_shards else None
    vehicle_steps = 0
    returns = 0
    for s in m.shards:
        stats = s.stats
        vehicle_steps += s.rows.get("/traffic", 0)
        has_stats = isinstance(stats.get("lane_changes"), dict)
        if read_shards:
            topics = ("/traffic",) if has_stats else ("/traffic", "/agents")
            data = read_shard(folder / s.file, topics)
            traffic = data.columns["/traffic"]
            pairs = np.unique(
                (traffic["world"].astype(np.uint64) << np.uint64(40)) | traffic["vehicle_id"]
            )
            assert vehicles is not None
            vehicles += len(pairs)
        if has_stats:
            for k, n in stats["lane_changes"].items():
                lane_changes[k] = lane_changes.get(k, 0) + int(n)
            lane_changes["partial"] += int(stats.get("partial_lane_changes", 0))
            returns += int(stats.get("returns", 0))
        elif read_shards:
            table = episode_table(data.columns["/agents"], dt)
            for k, n in lane_change_counts(table).items():
                lane_changes[k] += n
            returns += int(np.count_nonzero((table["kind"] == 1) & ~table["partial"]))
            from_rows += 1
    configs = _configs(m)
    return {
        "path": str(folder),
        "name": m.name,
        "version": m.version,
        "dataset_id": m.dataset_id,
        "format_version": m.format_version,
        "lcpipe_version": m.lcpipe_version,
        "created": m.created,
        "derived_from": m.derived_from,
        "behaviour_policy": m.behaviour_policy,
        "seeds": m.seeds,
        "eval_fraction": m.eval_fraction,
        "split_rule": m.split_rule,
        "episodes_by_split": split_counts(m),
        "shards": totals["shards"],
        "size_bytes": totals["size_bytes"],
        "steps": totals["steps"],
        "simulated_time_s": totals["steps"] * dt,
        "worlds_per_shard": worlds,
        "world_time_s": totals["steps"] * dt * worlds,
        "vehicle_steps": vehicle_steps,
        "vehicles": vehicles,
        "episodes": totals["episodes"],
        "rows": totals["rows"],
        "lane_changes": lane_changes,
        "lane_changes_source": "rows" if from_rows else "manifest",
        "returns_after_abort": returns,
        "recovered_shards": [s.file for s in m.shards if s.recovered],
        "partial_episodes": sum(len(s.partial_episodes) for s in m.shards),
        "configs": configs,
        "config": key_values(m.config),
    }


def _configs(m: Manifest) -> list[dict[str, Any]]:
    """Each config with its hash, shard count and key values (several in a merged dataset)."""
    counts: dict[str, int] = {}
    for s in m.shards:
        h = m.shard_config_hash(s)
        counts[h] = counts.get(h, 0) + 1
    hashes = list(dict.fromkeys([m.config_hash, *counts]))
    out = []
    for h in hashes:
        config = m.configs.get(h, m.config if h == m.config_hash else {})
        item: dict[str, Any] = {"config_hash": h, "shards": counts.get(h, 0)}
        if h != m.config_hash:
            item["differs_from_first"] = {k: b for k, _, b in config_diff(m.config, config)}
        out.append(item)
    return out


def diff_info(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> dict[str, Any]:
    """The dataset fields and dotted config keys whose values differ between two datasets."""
    ma, mb = load_manifest(a), load_manifest(b)
    fields = {}
    for key in ("name", "version", "behaviour_policy", "eval_fraction", "seeds", "dataset_id"):
        va, vb = getattr(ma, key), getattr(mb, key)
        if va != vb:
            fields[key] = [va, vb]
    ta, tb = ma.totals(), mb.totals()
    for key in ("shards", "steps", "episodes", "size_bytes"):
        if ta[key] != tb[key]:
            fields[key] = [ta[key], tb[key]]
    return {
        "a": str(a),
        "b": str(b),
        "fields": fields,
        "config": [list(d) for d in config_diff(ma.config, mb.config)],
        "same_config": ma.config_hash == mb.config_hash,
    }


__all__ = ["KEY_VALUES", "config_diff", "dataset_info", "diff_info", "key_values"]
