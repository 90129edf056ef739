"""Episodes of one shard from its ``/agents`` rows: one entry per episode, its outcome and returns.

An episode is the set of rows of a shard sharing ``episode_id``, ordered by ``step_index``; its
``final`` row is the state after its last action. The outcome follows the definition used
everywhere in lcpipe (``lcpipe.eval.metrics``): ``collided`` if any row has ``collided``, else
``aborted``, else ``completed`` (``terminated``), else ``truncated``, else ``unfinished``; a
truncation at the shard's last logged agent time is ``unfinished`` too (the simulator closes a
shard's log by truncating every running manoeuvre, so it was cut by the end of the log).

An episode is **partial** when rows of it were lost (a shard recovered from a truncated or corrupt
file): it has no ``final`` row, or its ``step_index`` values are not 0, 1, …, last. A partial
episode has no outcome of its own: it is counted as ``unfinished`` and listed by ``recover``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

#: Outcome names, in the order tables list them.
OUTCOMES: tuple[str, ...] = ("completed", "aborted", "truncated", "collided", "unfinished")


def classify_outcomes(
    collided: np.ndarray,
    aborted: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    cut_by_log_end: np.ndarray | bool = False,
) -> dict[str, np.ndarray]:
    """Per-episode outcome from its flags (any row), by precedence collided > aborted > completed
    > truncated > unfinished; a truncation ``cut_by_log_end`` is unfinished. Returns the
    exclusive boolean masks ``collided``, ``aborted``, ``completed``, ``truncated`` and the
    ``outcome`` names — the one rule every table of lcpipe uses."""
    collided = np.asarray(collided, dtype=bool)
    aborted = np.asarray(aborted, dtype=bool) & ~collided
    completed = np.asarray(terminated, dtype=bool) & ~collided & ~aborted
    truncated = np.asarray(truncated, dtype=bool) & ~collided & ~aborted & ~completed
    truncated &= ~np.asarray(cut_by_log_end, dtype=bool)
    outcome = np.full(len(collided), "unfinished", dtype="<U10")
    for name, flag in (
        ("truncated", truncated),
        ("completed", completed),
        ("aborted", aborted),
        ("collided", collided),
    ):
        outcome[flag] = name
    return {
        "collided": collided,
        "aborted": aborted,
        "completed": completed,
        "truncated": truncated,
        "outcome": outcome,
    }


#: Columns of :func:`episode_table`, with their meaning (documented in ``datasets/README.md``).
EPISODE_COLUMNS: dict[str, str] = {
    "episode_id": "episode id, unique within the shard (from 1)",
    "world": "world of the episode's vehicle",
    "vehicle_id": "the lane-changing vehicle",
    "kind": "AgentKind: 0 lane change, 1 return after abort",
    "origin_lane": "lane the manoeuvre started from",
    "target_lane": "lane it headed for",
    "start_step": "step of its first row",
    "end_step": "step of its last row",
    "start_time_s": "time_s of its first row [s]",
    "duration_s": "time_s of the last row minus the first's: actions x dt [s]",
    "rows": "agent rows of the episode (actions + the final row)",
    "actions": "actions taken (rows without final)",
    "outcome": "completed | aborted | truncated | collided | unfinished",
    "partial": "rows of it were lost (no final row, or a gap in step_index)",
    "R": "return R = R_acce + R_rate + R_time (paper eq. 6)",
    "R_acce": "sum of r_acce over its rows",
    "R_rate": "sum of r_rate over its rows",
    "R_time": "sum of r_time over its rows",
    "peak_yaw_rate_radps": "max |yaw_rate_radps| over its rows [rad/s]",
    "peak_action_radps2": "max |action_yaw_accel_radps2| over its rows [rad/s^2]",
}


def episode_table(agents: Mapping[str, np.ndarray], dt_s: float = 0.1) -> dict[str, np.ndarray]:
    """One entry per episode of one shard's ``/agents`` columns (see :data:`EPISODE_COLUMNS`),
    ordered by ``episode_id``. ``dt_s`` is the step, the tolerance of the log-end test."""
    episode = np.asarray(agents["episode_id"], dtype=np.uint64)
    n = len(episode)
    if n == 0:
        return _empty()
    step_index = np.asarray(agents["step_index"], dtype=np.int64)
    order = np.lexsort((step_index, episode))
    ep = episode[order]
    starts = np.flatnonzero(np.concatenate(([True], ep[1:] != ep[:-1])))
    counts = np.diff(np.append(starts, n))
    ends = starts + counts - 1

    def col(name: str) -> np.ndarray:
        return np.asarray(agents[name])[order]

    def anyof(name: str) -> np.ndarray:
        return np.logical_or.reduceat(col(name).astype(bool), starts)

    def total(name: str) -> np.ndarray:
        return np.add.reduceat(col(name).astype(np.float64), starts)

    k = step_index[order]
    final = col("final").astype(bool)
    n_final = np.add.reduceat(final.astype(np.int64), starts)
    contiguous = (k[starts] == 0) & (k[ends] == counts - 1)
    partial = ~(contiguous & final[ends] & (n_final == 1))
    time_s = col("time_s").astype(np.float64)

    cut = time_s[ends] >= time_s.max() - 0.5 * dt_s  # truncated by the end of the log
    flags = classify_outcomes(
        anyof("collided"), anyof("aborted"), anyof("terminated"), anyof("truncated"), cut
    )
    outcome = flags["outcome"].astype(object)
    outcome[partial] = "unfinished"
    r_acce, r_rate, r_time = total("r_acce"), total("r_rate"), total("r_time")
    return {
        "episode_id": ep[starts],
        "world": col("world")[starts].astype(np.uint32),
        "vehicle_id": col("vehicle_id")[starts].astype(np.uint64),
        "kind": col("kind")[starts].astype(np.uint32),
        "origin_lane": col("origin_lane")[starts].astype(np.int32),
        "target_lane": col("target_lane")[starts].astype(np.int32),
        "start_step": col("step")[starts].astype(np.uint64),
        "end_step": col("step")[ends].astype(np.uint64),
        "start_time_s": time_s[starts],
        "duration_s": time_s[ends] - time_s[starts],
        "rows": counts.astype(np.int64),
        "actions": (counts - n_final).astype(np.int64),
        "outcome": outcome.astype(str),
        "partial": partial,
        "R": r_acce + r_rate + r_time,
        "R_acce": r_acce,
        "R_rate": r_rate,
        "R_time": r_time,
        "peak_yaw_rate_radps": np.maximum.reduceat(
            np.abs(col("yaw_rate_radps").astype(np.float64)), starts
        ),
        "peak_action_radps2": np.maximum.reduceat(
            np.abs(col("action_yaw_accel_radps2").astype(np.float64)), starts
        ),
    }


def _empty() -> dict[str, np.ndarray]:
    dtypes = {
        "episode_id": np.uint64,
        "world": np.uint32,
        "vehicle_id": np.uint64,
        "kind": np.uint32,
        "origin_lane": np.int32,
        "target_lane": np.int32,
        "start_step": np.uint64,
        "end_step": np.uint64,
        "rows": np.int64,
        "actions": np.int64,
        "outcome": np.str_,
        "partial": np.bool_,
    }
    return {name: np.empty(0, dtypes.get(name, np.float64)) for name in EPISODE_COLUMNS}


def lane_change_counts(episodes: Mapping[str, np.ndarray]) -> dict[str, int]:
    """Lane changes (kind 0) by outcome, plus ``partial``: the counts ``info`` shows."""
    lc = np.asarray(episodes["kind"]) == 0
    outcome = np.asarray(episodes["outcome"])[lc]
    out = {name: int(np.count_nonzero(outcome == name)) for name in OUTCOMES}
    out["partial"] = int(np.count_nonzero(np.asarray(episodes["partial"])[lc]))
    return out


def partial_episode_ids(agents: Mapping[str, np.ndarray]) -> list[int]:
    """Ids of the episodes with rows lost (see the module docstring), sorted."""
    table = episode_table(agents)
    return [int(i) for i in table["episode_id"][table["partial"]]]


__all__ = [
    "EPISODE_COLUMNS",
    "OUTCOMES",
    "classify_outcomes",
    "episode_table",
    "lane_change_counts",
    "partial_episode_ids",
]
