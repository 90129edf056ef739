"""Offline replay loader: (s, a, r, s′, terminated, truncated) tuples rebuilt from ``/agents`` logs.

Each logged agent row holds the state of one lane-changing vehicle at one step, the action taken
there and the reward components; an episode ends with a ``final`` row holding the state it ended
in and its outcome flags. A transition pairs an action row with the next row of the same episode:

    s  = observation(row k),  a = action(row k),  s′ = observation(row k+1),
    r  = −w_acce·|a| − w_rate·|ω(row k+1)| − w_time·|Δd_lat(row k+1)|      (paper eqs. 3–6)
    terminated = row k+1 is final and the manoeuvre completed,
    truncated  = row k+1 is final and it was truncated (time limit, road end, log end, a crash)
                 or aborted.

The observation spec and the reward weights are the *training* config's, not the simulator's, so one
dataset serves several specs and reward weightings; with the simulator's own weights the rewards
equal the logged ones. The same pairing serves the simulator-in-the-loop trainer, which feeds the
rows of each step as they come (rows still waiting for their successor are carried over).
"""

from __future__ import annotations

import glob
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lcpipe.config import RewardConfig
from lcpipe.data.dataset import load_manifest
from lcpipe.data.reader import read_shard
from lcpipe.errors import DataFormatError, DatasetError
from lcpipe.observation import build_observation, spec_fields

log = logging.getLogger(__name__)

#: Bits of a global episode id: dataset (8) | shard (24) | episode within the shard (32).
_SHARD_SHIFT = 32
_DATASET_SHIFT = 56

TRANSITION_KEYS = ("obs", "action", "reward", "next_obs", "terminated", "truncated", "episode_id")


def step_reward(
    action_radps2: np.ndarray,
    next_yaw_rate_radps: np.ndarray,
    next_lateral_deviation_m: np.ndarray,
    weights: RewardConfig,
) -> np.ndarray:
    """The per-step reward r = r_acce + r_rate + r_time (paper eqs. 3–5) with ``weights``."""
    return -(
        weights.w_acce * np.abs(action_radps2)
        + weights.w_rate * np.abs(next_yaw_rate_radps)
        + weights.w_time * np.abs(next_lateral_deviation_m)
    )


def pair_transitions(
    rows: Mapping[str, np.ndarray], spec: str, weights: RewardConfig
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Transitions from agent rows (any order), and the indices of action rows that have no
    successor yet (an episode cut by a truncated log, or still running in a live simulation)."""
    return pair_rows(pairing_columns(rows, spec), weights)


def pairing_columns(rows: Mapping[str, np.ndarray], spec: str) -> dict[str, np.ndarray]:
    """What :func:`pair_rows` reads of agent rows: ids, step index and flags, the observation
    (n, dim) of ``spec``, and the action and next-state values of the reward (eqs. 3–5)."""
    return {
        "episode_id": np.asarray(rows["episode_id"], dtype=np.int64),
        "step_index": np.asarray(rows["step_index"], dtype=np.int64),
        "final": np.asarray(rows["final"], dtype=bool),
        "obs": build_observation(rows, spec),
        "action": np.asarray(rows["action_yaw_accel_radps2"]),
        "yaw_rate_radps": np.asarray(rows["yaw_rate_radps"]),
        "lateral_deviation_m": np.asarray(rows["lateral_deviation_m"]),
        "terminated": np.asarray(rows["terminated"], dtype=bool),
        "truncated": np.asarray(rows["truncated"], dtype=bool)
        | np.asarray(rows["aborted"], dtype=bool),  # aborts end an episode like a time limit
    }


def pair_rows(
    columns: Mapping[str, np.ndarray], weights: RewardConfig
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """:func:`pair_transitions` on the :func:`pairing_columns` of the rows."""
    episode, step_index = columns["episode_id"], columns["step_index"]
    # Logged rows are in time order, so a stable sort by episode (a linear-time radix sort for
    # integers) already orders each episode by step; other orders fall back to a full lexsort.
    order = np.argsort(episode, kind="stable")
    ep, k = episode[order], step_index[order]
    same_episode = ep[1:] == ep[:-1]
    if (same_episode & (k[1:] <= k[:-1])).any():
        order = np.lexsort((step_index, episode))
        ep, k = episode[order], step_index[order]
        same_episode = ep[1:] == ep[:-1]
    final = columns["final"]
    final_sorted = final[order]
    has_next = np.zeros(len(order), dtype=bool)
    has_next[:-1] = same_episode & (k[1:] == k[:-1] + 1)
    i = (~final_sorted & has_next).nonzero()[0]
    row, nxt = order[i], order[i + 1]  # each action row and its successor
    action, obs = columns["action"][row], columns["obs"]
    next_final = final[nxt]
    transitions = {
        "obs": obs[row],
        "action": action.astype(np.float32),
        "reward": step_reward(
            action,
            columns["yaw_rate_radps"][nxt],
            columns["lateral_deviation_m"][nxt],
            weights,
        ).astype(np.float32),
        "next_obs": obs[nxt],
        "terminated": next_final & columns["terminated"][nxt],
        "truncated": next_final & columns["truncated"][nxt],
        "episode_id": ep[i],
    }
    waiting = order[~final_sorted & ~has_next]
    waiting.sort()
    return transitions, waiting


def concat_transitions(blocks: Sequence[Mapping[str, np.ndarray]], obs_dim: int) -> dict:
    """Concatenate transition blocks (an empty list gives zero transitions of ``obs_dim``)."""
    if not blocks:
        empty = {k: np.zeros(0, dtype=np.float32) for k in ("action", "reward")}
        empty.update(
            obs=np.zeros((0, obs_dim), np.float32), next_obs=np.zeros((0, obs_dim), np.float32)
        )
        empty.update(terminated=np.zeros(0, bool), truncated=np.zeros(0, bool))
        empty["episode_id"] = np.zeros(0, np.int64)
        return empty
    return {k: np.concatenate([b[k] for b in blocks]) for k in TRANSITION_KEYS}


@dataclass
class LoadReport:
    """What the loader read, for the run's record and the user."""

    dataset_ids: list[str] = field(default_factory=list)
    shards: int = 0
    recovered_shards: int = 0
    warnings: list[str] = field(default_factory=list)
    transitions: dict[str, int] = field(default_factory=dict)  # per split
    episodes: dict[str, int] = field(default_factory=dict)
    cut_episodes: int = 0  # episodes whose end was lost in a truncated shard


def expand_dataset_paths(patterns: Sequence[str | Path]) -> list[Path]:
    """Dataset folders from paths or glob patterns, in a stable order; a pattern that matches
    nothing is an error naming it."""
    out: list[Path] = []
    for pattern in patterns:
        text = str(pattern)
        matches = sorted(glob.glob(text)) if glob.has_magic(text) else [text]
        if not matches or not Path(matches[0]).exists():
            raise DatasetError(f"{text}: no dataset found there (expected a dataset folder)")
        out.extend(Path(m) for m in matches)
    return list(dict.fromkeys(out))


def load_transitions(
    datasets: Sequence[str | Path],
    spec: str,
    weights: RewardConfig,
    *,
    max_transitions: int | None = None,
) -> tuple[dict[str, dict[str, np.ndarray]], LoadReport]:
    """All transitions of the datasets' ``/agents`` topics, split by the manifests' episode split
    into ``{"train": ..., "eval": ...}``. Episode ids are made unique across datasets and shards.

    Truncated or corrupt shards contribute what they hold in complete chunks, with a warning.
    The whole set is held in memory: when the manifests announce more agent rows than
    ``max_transitions`` this raises a DatasetError with the sizes instead of running out of
    memory.
    """
    report = LoadReport()
    obs_dim = len(spec_fields(spec))
    blocks: dict[str, list[dict[str, np.ndarray]]] = {"train": [], "eval": []}
    folders = expand_dataset_paths(datasets)
    if len(folders) >= 2 ** (64 - _DATASET_SHIFT - 1):
        raise DatasetError(f"too many datasets at once ({len(folders)})")
    manifests = [load_manifest(folder) for folder in folders]
    announced = sum(m.totals()["rows"].get("/agents", 0) for m in manifests)
    if max_transitions is not None and announced > max_transitions:
        bytes_needed = announced * (2 * obs_dim * 4 + 20)
        raise DatasetError(
            f"{', '.join(map(str, folders))}: {announced:,} agent rows "
            f"(~{bytes_needed / 1e9:.1f} GB as transitions) exceed the replay capacity of "
            f"{max_transitions:,}; raise replay.capacity or train on fewer shards"
        )
    for d, (folder, manifest) in enumerate(zip(folders, manifests, strict=True)):
        report.dataset_ids.append(manifest.dataset_id)
        for entry in manifest.shards:
            path = folder / entry.file
            shard = read_shard(path, ("/agents",))
            report.shards += 1
            if shard.warning:
                report.recovered_shards += 1
                report.warnings.append(shard.warning)
                log.warning(shard.warning)
            rows = shard.columns["/agents"]
            if len(rows["episode_id"]) == 0:
                continue
            transitions, waiting = pair_transitions(rows, spec, weights)
            report.cut_episodes += len(np.unique(rows["episode_id"][waiting]))
            is_eval = manifest.is_eval_entry(entry, transitions["episode_id"])
            transitions["episode_id"] = (
                (np.int64(d) << _DATASET_SHIFT)
                | (np.int64(entry.shard_index) << _SHARD_SHIFT)
                | transitions["episode_id"]
            )
            for split, mask in (("train", ~is_eval), ("eval", is_eval)):
                blocks[split].append({k: v[mask] for k, v in transitions.items()})
    out = {split: concat_transitions(b, obs_dim) for split, b in blocks.items()}
    for split, t in out.items():
        report.transitions[split] = len(t["action"])
        report.episodes[split] = len(np.unique(t["episode_id"]))
    if sum(report.transitions.values()) == 0:
        raise DataFormatError(
            f"{', '.join(map(str, folders))}: no lane-change transitions in the /agents topic "
            f"(were lane changes commanded? check lane_change.command_rate_per_s)"
        )
    return out, report
