"""Lane-change metrics computed from logged agent rows, and their per policy x scenario summary.

Input
-----
``rows`` is a mapping of equal-length column arrays of the ``/agents`` topic (a dict of numpy
arrays or a ``pyarrow.Table``): one row per lane-changing vehicle per step. An *episode* is the set
of rows sharing ``episode_id`` (and ``shard`` when that column is present, so rows of several shards
can be concatenated); within an episode rows are ordered by ``step_index``. The row with ``final``
set is the state after the episode's last action (its action and rewards are 0); the outcome flags
(``terminated``, ``truncated``, ``aborted``, ``collided``) may be set on the last action row or on
the final row (lcpipe.sim sets them on the final row): a flag on any row of an episode counts.

Definitions (one of each, used everywhere in lcpipe)
---------------------------------------------------
Outcome
    ``collided`` if any row has ``collided``; else ``aborted`` if any row has ``aborted``; else
    ``completed`` if any row has ``terminated``; else ``truncated`` if any row has ``truncated``;
    else ``unfinished`` (the log ended while the manoeuvre was still running; such episodes are
    excluded from every rate and mean and only counted). The simulator closes a shard by
    truncating every running manoeuvre, so a truncated episode whose last row is at the last
    ``time_s`` of its shard (of all rows without a ``shard`` column) is also ``unfinished``:
    it was cut by the end of the log, not by the time limit or the road end
    (``censor_log_end=False`` keeps it truncated).
Duration
    ``time_s`` of the last row minus ``time_s`` of the first, i.e. (number of actions) x dt.
Returns, paper eq. (6)
    ``R_acce``, ``R_rate``, ``R_time`` are the sums of the logged per-step components
    ``r_acce``, ``r_rate``, ``r_time`` over the episode's rows (eqs. 3-5; the weights were applied
    by the simulator); ``R = R_acce + R_rate + R_time``.
Lateral acceleration (relative to the lane)
    a_lat = v * (omega - kappa * v): the speed ``speed_mps`` times the yaw rate ``yaw_rate_radps``
    less the yaw rate of following the road (``curvature_1pm`` times speed). It is the part of the
    centripetal acceleration v*omega that the manoeuvre adds to the lane's own (R79 speaks of the
    lateral acceleration "in addition to" that of the lane curvature), is defined on every row
    without differentiating positions, and equals the second time-derivative of the lateral
    offset d up to a factor 1/cos(heading) (< 0.3 % for a 3.75 m lane change in 4 s at 25 m/s) and
    the a*sin(heading) term of speed changes. (The curvature term uses the road curvature at the
    vehicle and neglects the 1/(1 - kappa*d) offset factor.)
Lateral jerk
    The derivative of the 0.5 s centred moving average of a_lat: ``(abar[i+1] - abar[i-1]) /
    (2 dt)`` with abar the mean over ``2h+1`` samples, ``h = floor(window / (2 dt))``: the
    smallest odd count covering the window (5 samples at dt = 0.1 s, 11 = 0.55 s at 0.05 s).
    Beyond the first and last row of an episode a_lat is held at its first and last logged
    value; for a manoeuvre starting from lane keeping this is the R79 convention of a half-second
    average over a signal that was zero before. A one-row episode has zero jerk. The average
    smooths steps in the yaw acceleration: for a quintic of 3.75 m in 4 s the raw jerk peaks at
    3.5 m/s^3 at the start, its half-second average at 2.2 m/s^3 (at the logged times).
Peak yaw rate
    max |``yaw_rate_radps``| over the episode (the world yaw rate the reward penalises, eq. 4).
Lateral overshoot
    How far the vehicle went past the target-lane centre, in metres, >= 0:
    ``max(0, max_i(-sign(e0) * e_i))`` with e = ``lateral_deviation_m`` (target centre - d) and
    e0 the episode's ``initial_lateral_deviation_m`` (the first row's ``lateral_deviation_m`` when
    that is 0). With no initial deviation at all, any departure counts: max |e|.
Comfort and time limits
    ``iso11270_comfort``: peak |a_lat| <= 3 m/s^2 and peak |jerk| <= 5 m/s^3 (ISO 11270);
    ``completed_within_5s``: completed with duration <= 5 s (UNECE R79). Thresholds live in
    :class:`~lcpipe.eval.config.MetricsConfig`.

Summary
-------
:func:`summarize` groups episodes by (``policy``, ``scenario``) and reports, for the lane changes
(kind 0) whose outcome is known: the counts; the completion, abort, truncation, collision and
completed-within-5 s rates (over attempts); and over *completed* lane changes only, the mean of
duration, R and its components, the comfort metrics and the ISO comfort rate, plus 95th
percentiles of duration, peak a_lat, peak jerk and peak yaw rate. (Means over completed episodes
because a truncated episode's duration is the time limit and an aborted one's return is cut short,
which would make the means uninterpretable.) Every mean and rate has a seeded percentile-bootstrap
interval: attempts are resampled with replacement, and a mean over completed episodes is
recomputed in each resample as a ratio (so the randomness of how many completed is included).

A caution on the reward (paper eqs. 3-6)
----------------------------------------
The return favours slow manoeuvres. For a rest-to-rest quintic lane change of D = 3.75 m in T
seconds at speed v, the sums over steps scale as R_acce ~ -1/(v T^2) and R_rate ~ -1/(v T) (a
faster manoeuvre needs more yaw acceleration and yaw rate, and a slower vehicle more of both for
the same lateral motion) while R_time ~ -T grows only slowly, because eq. (5) weighs the deviation
with 0.05 per metre and step. The best quintic duration under eq. (6) is 4.2 s at 120 km/h,
4.7 s at 25 m/s, 4.8 s at 80 km/h and 5.6 s at 15 m/s (tests/eval/test_reward_tradeoff.py): at
the 5 s limit of UNECE R79 on a highway and beyond it in slower traffic. Near the target the time
term all but vanishes: a residual 0.15 m costs 0.0075 per step, less than a 0.01 rad/s yaw rate
costs, so a policy trained on this reward is expected to creep onto the lane centre, and the
measured duration (which needs small heading and yaw rate as well) grows with it. The yaw-rate
term also penalises following a curved road (|omega| = kappa v per step), so on curves it pushes
towards ending the episode, not towards comfort. Report duration and the 5 s rate beside R; a
higher R is not a better lane change by every measure.
"""

from __future__ import annotations

import warnings
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from lcpipe.data.episodes import classify_outcomes
from lcpipe.errors import DataFormatError
from lcpipe.eval.config import MetricsConfig

#: Simulation step when it can be inferred neither from ``time_s`` nor from the caller [s].
DEFAULT_DT_S = 0.1

#: Agent-row columns the metrics need.
REQUIRED_COLUMNS: tuple[str, ...] = (
    "episode_id",
    "step_index",
    "kind",
    "final",
    "speed_mps",
    "yaw_rate_radps",
    "curvature_1pm",
    "lateral_deviation_m",
    "initial_lateral_deviation_m",
    "r_acce",
    "r_rate",
    "r_time",
    "terminated",
    "truncated",
    "aborted",
    "collided",
)

#: Columns copied from an episode's first row into its metrics, when present in the rows.
_IDENTITY_COLUMNS: tuple[str, ...] = (
    "shard",
    "world",
    "vehicle_id",
    "target_lane",
    "origin_lane",
)

#: Per-episode metric columns averaged over completed lane changes in :func:`summarize`.
COMPLETED_MEAN_METRICS: tuple[str, ...] = (
    "duration_s",
    "R",
    "R_acce",
    "R_rate",
    "R_time",
    "peak_lat_accel_mps2",
    "rms_lat_accel_mps2",
    "peak_lat_jerk_mps3",
    "peak_yaw_rate_radps",
    "lateral_overshoot_m",
    "final_lateral_error_m",
)

#: Per-episode metric columns whose 95th percentile over completed lane changes is reported.
P95_METRICS: tuple[str, ...] = (
    "duration_s",
    "peak_lat_accel_mps2",
    "peak_lat_jerk_mps3",
    "peak_yaw_rate_radps",
)

#: Summary rate columns over attempts: name -> per-episode boolean it averages.
ATTEMPT_RATES: dict[str, str] = {
    "completion_rate": "completed",
    "abort_rate": "aborted",
    "truncation_rate": "truncated",
    "collision_rate": "collided",
    "completed_within_5s_rate": "completed_within_5s",
}


# ---------------------------------------------------------------------------------------------
# Input handling
# ---------------------------------------------------------------------------------------------


def as_columns(table: Any) -> dict[str, np.ndarray]:
    """Columns of a mapping of arrays or a ``pyarrow.Table`` as a dict of numpy arrays."""
    if hasattr(table, "column_names") and hasattr(table, "column"):
        return {name: table.column(name).to_numpy() for name in table.column_names}
    if not isinstance(table, Mapping):
        raise DataFormatError(
            f"expected a mapping of column arrays or a pyarrow.Table, got {type(table).__name__}"
        )
    columns = {str(k): np.asarray(v) for k, v in table.items()}
    lengths = {k: len(v) for k, v in columns.items() if v.ndim == 1}
    bad = [k for k, v in columns.items() if v.ndim != 1]
    if bad:
        raise DataFormatError(f"columns must be one-dimensional arrays: {bad}")
    if len(set(lengths.values())) > 1:
        raise DataFormatError(f"columns have different lengths: {lengths}")
    return columns


def _require(columns: Mapping[str, np.ndarray], names: Sequence[str], what: str) -> None:
    missing = [n for n in names if n not in columns]
    if missing:
        raise DataFormatError(f"{what} lack columns {missing} (have: {sorted(columns)})")


def _n_rows(columns: Mapping[str, np.ndarray]) -> int:
    return len(next(iter(columns.values()))) if columns else 0


class _Episodes:
    """Rows sorted by (shard, episode_id, step_index) and the segment of each episode."""

    def __init__(self, columns: Mapping[str, np.ndarray]) -> None:
        key_names = [c for c in ("shard", "episode_id") if c in columns]
        keys = [np.asarray(columns[c]) for c in key_names]
        step = np.asarray(columns["step_index"]).astype(np.int64)
        self.order = np.lexsort((step, *reversed(keys)))
        n = len(self.order)
        if n > 1:
            new = np.zeros(n - 1, dtype=bool)
            for k in keys:
                ks = k[self.order]
                new |= ks[1:] != ks[:-1]
            step_sorted = step[self.order]
            dup = ~new & (step_sorted[1:] <= step_sorted[:-1])
            if dup.any():
                i = int(np.flatnonzero(dup)[0])
                ident = {c: k[self.order][i].item() for c, k in zip(key_names, keys, strict=True)}
                raise DataFormatError(
                    f"agent rows: episode {ident} has step_index {int(step_sorted[i + 1])} "
                    "twice; rows of several shards need a 'shard' column to tell them apart"
                )
            self.starts = np.concatenate([[0], np.flatnonzero(new) + 1])
        else:
            self.starts = np.zeros(n, dtype=np.int64)
        self.counts = np.diff(np.append(self.starts, n))
        self.ends = self.starts + self.counts - 1
        self.segment = np.repeat(np.arange(len(self.starts)), self.counts)

    def sorted(self, column: np.ndarray) -> np.ndarray:
        return np.asarray(column)[self.order]

    def first(self, column: np.ndarray) -> np.ndarray:
        return self.sorted(column)[self.starts]

    def last(self, column: np.ndarray) -> np.ndarray:
        return self.sorted(column)[self.ends]

    def sum(self, sorted_values: np.ndarray) -> np.ndarray:
        return np.add.reduceat(sorted_values, self.starts)

    def any(self, sorted_values: np.ndarray) -> np.ndarray:
        return np.logical_or.reduceat(sorted_values.astype(bool), self.starts)

    def max(self, sorted_values: np.ndarray) -> np.ndarray:
        return np.fmax.reduceat(sorted_values, self.starts)

    def shifted(self, sorted_values: np.ndarray, k: int) -> np.ndarray:
        """Value k rows later (earlier for k < 0) in the same episode, held at its ends."""
        idx = np.arange(len(sorted_values)) + k
        idx = np.clip(idx, self.starts[self.segment], self.ends[self.segment])
        return sorted_values[idx]


def infer_dt(rows: Any, default_s: float = DEFAULT_DT_S) -> float:
    """The step [s]: median of consecutive ``time_s`` differences within episodes, else default."""
    columns = as_columns(rows)
    if "time_s" not in columns or _n_rows(columns) < 2:
        return float(default_s)
    eps = _Episodes(columns)
    t = eps.sorted(columns["time_s"]).astype(np.float64)
    same = eps.segment[1:] == eps.segment[:-1]
    diffs = np.diff(t)[same]
    diffs = diffs[np.isfinite(diffs) & (diffs > 0)]
    return float(np.median(diffs)) if diffs.size else float(default_s)


def _jerk_half_width(window_s: float, dt_s: float) -> int:
    return max(0, int(np.floor(round(window_s / dt_s, 6) / 2.0)))


def _lateral_signals_sorted(
    columns: Mapping[str, np.ndarray], eps: _Episodes, dt_s: float, window_s: float
) -> tuple[np.ndarray, np.ndarray]:
    v = eps.sorted(columns["speed_mps"]).astype(np.float64)
    omega = eps.sorted(columns["yaw_rate_radps"]).astype(np.float64)
    kappa = eps.sorted(columns["curvature_1pm"]).astype(np.float64)
    a_lat = v * (omega - kappa * v)
    h = _jerk_half_width(window_s, dt_s)
    # abar[i+1] - abar[i-1] telescopes to the four samples at the window edges.
    diff = (
        eps.shifted(a_lat, h + 1)
        + eps.shifted(a_lat, h)
        - eps.shifted(a_lat, -h)
        - eps.shifted(a_lat, -h - 1)
    )
    jerk = diff / ((2 * h + 1) * 2.0 * dt_s)
    return a_lat, jerk


def _resolve_dt(columns: Mapping[str, np.ndarray], dt_s: float | None) -> float:
    dt = infer_dt(columns) if dt_s is None else float(dt_s)
    if not np.isfinite(dt) or dt <= 0:
        raise DataFormatError(f"agent rows: time step dt = {dt!r} s must be positive")
    return dt


def lateral_signals(
    rows: Any, *, dt_s: float | None = None, cfg: MetricsConfig | None = None
) -> dict[str, np.ndarray]:
    """Per-row lateral acceleration [m/s^2] and lateral jerk [m/s^3], in the rows' own order.

    Returns ``{"lat_accel_mps2": ..., "lat_jerk_mps3": ...}`` as defined in the module docstring.
    """
    cfg = cfg or MetricsConfig()
    columns = as_columns(rows)
    _require(
        columns,
        ("episode_id", "step_index", "speed_mps", "yaw_rate_radps", "curvature_1pm"),
        "agent rows",
    )
    n = _n_rows(columns)
    if n == 0:
        return {"lat_accel_mps2": np.zeros(0), "lat_jerk_mps3": np.zeros(0)}
    eps = _Episodes(columns)
    a_lat, jerk = _lateral_signals_sorted(
        columns, eps, _resolve_dt(columns, dt_s), cfg.jerk_window_s
    )
    out_a, out_j = np.empty(n), np.empty(n)
    out_a[eps.order], out_j[eps.order] = a_lat, jerk
    return {"lat_accel_mps2": out_a, "lat_jerk_mps3": out_j}


# ---------------------------------------------------------------------------------------------
# Per-episode metrics
# ---------------------------------------------------------------------------------------------


def _empty_metrics(columns: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {"episode_id": np.zeros(0, dtype=np.uint64)}
    for c in _IDENTITY_COLUMNS:
        if c in columns:
            out[c] = np.zeros(0, dtype=np.asarray(columns[c]).dtype)
    out["kind"] = np.zeros(0, dtype=np.int64)
    out["start_time_s"] = np.zeros(0)
    out["n_steps"] = np.zeros(0, dtype=np.int64)
    out["outcome"] = np.zeros(0, dtype="<U10")
    for name in ("completed", "collided", "aborted", "truncated"):
        out[name] = np.zeros(0, dtype=bool)
    for name in COMPLETED_MEAN_METRICS:
        out[name] = np.zeros(0)
    out["iso11270_comfort"] = np.zeros(0, dtype=bool)
    out["completed_within_5s"] = np.zeros(0, dtype=bool)
    return out


def episode_metrics(
    rows: Any,
    *,
    dt_s: float | None = None,
    kind: int | None = 0,
    censor_log_end: bool = True,
    cfg: MetricsConfig | None = None,
) -> dict[str, np.ndarray]:
    """One entry per episode: identity, outcome, duration, returns (eq. 6) and comfort metrics.

    ``rows`` are agent rows (see the module docstring); ``dt_s`` is the step, inferred from
    ``time_s`` when None; ``kind`` keeps the episodes of that kind (0: lane changes, 1: returns
    after an abort; None keeps all); ``censor_log_end`` counts truncations at the end of a
    shard's log as unfinished. Episodes are ordered by (shard, episode_id). Columns:

    ``episode_id``, [``shard``, ``world``, ``vehicle_id``, ``target_lane``, ``origin_lane`` when
    in the rows], ``kind``, ``start_time_s``, ``n_steps`` (actions taken), ``outcome`` (one of
    :data:`OUTCOMES`), booleans ``completed``, ``collided``, ``aborted``, ``truncated``, floats
    ``duration_s``, ``R``, ``R_acce``, ``R_rate``, ``R_time``, ``peak_lat_accel_mps2``,
    ``rms_lat_accel_mps2``, ``peak_lat_jerk_mps3``, ``peak_yaw_rate_radps``,
    ``lateral_overshoot_m``, ``final_lateral_error_m`` (|lateral deviation| on the last row), and
    booleans ``iso11270_comfort``, ``completed_within_5s``.
    """
    cfg = cfg or MetricsConfig()
    columns = as_columns(rows)
    _require(columns, REQUIRED_COLUMNS, "agent rows")
    if _n_rows(columns) == 0:
        return _empty_metrics(columns)
    dt = _resolve_dt(columns, dt_s)
    eps = _Episodes(columns)

    out: dict[str, np.ndarray] = {"episode_id": eps.first(columns["episode_id"])}
    for c in _IDENTITY_COLUMNS:
        if c in columns:
            out[c] = eps.first(columns[c])
    out["kind"] = eps.first(columns["kind"]).astype(np.int64)
    if "time_s" in columns:
        t_first = eps.first(columns["time_s"]).astype(np.float64)
        duration = eps.last(columns["time_s"]).astype(np.float64) - t_first
    else:
        step = columns["step_index"].astype(np.int64)
        t_first = np.full(len(eps.starts), np.nan)
        duration = (eps.last(step) - eps.first(step)) * dt
    out["start_time_s"] = t_first
    n_final = eps.sum(eps.sorted(columns["final"]).astype(np.int64))
    out["n_steps"] = (eps.counts - n_final).astype(np.int64)

    # Outcome, by precedence: collided > aborted > completed > truncated > unfinished.
    cut = np.zeros(len(eps.starts), dtype=bool)
    if censor_log_end and "time_s" in columns:
        t_all = np.asarray(columns["time_s"], dtype=np.float64)
        t_last = eps.last(t_all)
        if "shard" in columns:
            shards, inverse = np.unique(np.asarray(columns["shard"]), return_inverse=True)
            log_end = np.full(len(shards), -np.inf)
            np.maximum.at(log_end, inverse, t_all)
            episode_log_end = log_end[np.searchsorted(shards, eps.first(columns["shard"]))]
        else:
            episode_log_end = np.full(len(eps.starts), t_all.max())
        cut = t_last >= episode_log_end - 0.5 * dt
    flags = classify_outcomes(
        eps.any(eps.sorted(columns["collided"])),
        eps.any(eps.sorted(columns["aborted"])),
        eps.any(eps.sorted(columns["terminated"])),
        eps.any(eps.sorted(columns["truncated"])),
        cut,
    )
    outcome = flags["outcome"]
    completed, collided = flags["completed"], flags["collided"]
    aborted, truncated = flags["aborted"], flags["truncated"]
    out["outcome"] = outcome
    out["completed"], out["collided"] = completed, collided
    out["aborted"], out["truncated"] = aborted, truncated

    out["duration_s"] = duration
    r_acce = eps.sum(eps.sorted(columns["r_acce"]).astype(np.float64))
    r_rate = eps.sum(eps.sorted(columns["r_rate"]).astype(np.float64))
    r_time = eps.sum(eps.sorted(columns["r_time"]).astype(np.float64))
    out["R"] = r_acce + r_rate + r_time
    out["R_acce"], out["R_rate"], out["R_time"] = r_acce, r_rate, r_time

    a_lat, jerk = _lateral_signals_sorted(columns, eps, dt, cfg.jerk_window_s)
    out["peak_lat_accel_mps2"] = eps.max(np.abs(a_lat))
    out["rms_lat_accel_mps2"] = np.sqrt(eps.sum(a_lat**2) / eps.counts)
    out["peak_lat_jerk_mps3"] = eps.max(np.abs(jerk))
    omega = eps.sorted(columns["yaw_rate_radps"]).astype(np.float64)
    out["peak_yaw_rate_radps"] = eps.max(np.abs(omega))

    dev = eps.sorted(columns["lateral_deviation_m"]).astype(np.float64)
    e0 = eps.first(columns["initial_lateral_deviation_m"]).astype(np.float64)
    e0 = np.where(e0 == 0, dev[eps.starts], e0)
    direction = np.sign(e0)[eps.segment]
    past = np.where(direction == 0, np.abs(dev), -direction * dev)
    out["lateral_overshoot_m"] = np.maximum(0.0, eps.max(past)) + 0.0  # no -0.0
    out["final_lateral_error_m"] = np.abs(dev[eps.ends])

    out["iso11270_comfort"] = (out["peak_lat_accel_mps2"] <= cfg.comfort_lat_accel_max_mps2) & (
        out["peak_lat_jerk_mps3"] <= cfg.comfort_lat_jerk_max_mps3
    )
    out["completed_within_5s"] = completed & (duration <= cfg.lane_change_time_max_s + 1e-9)

    if kind is not None:
        keep = out["kind"] == kind
        out = {k: v[keep] for k, v in out.items()}
    return out


# ---------------------------------------------------------------------------------------------
# Combining and summarising
# ---------------------------------------------------------------------------------------------


def with_labels(episodes: Any, *, policy: str, scenario: str) -> dict[str, np.ndarray]:
    """A copy of per-episode metrics with constant ``policy`` and ``scenario`` columns."""
    columns = as_columns(episodes)
    n = _n_rows(columns)
    return {"policy": np.full(n, policy), "scenario": np.full(n, scenario), **columns}


def concat_columns(tables: Sequence[Any]) -> dict[str, np.ndarray]:
    """Concatenate column tables with the same column names (the first table's order)."""
    cols = [as_columns(t) for t in tables]
    if not cols:
        return {}
    names = list(cols[0])
    for i, c in enumerate(cols[1:], start=1):
        if set(c) != set(names):
            diff = sorted(set(c) ^ set(names))
            raise DataFormatError(f"table {i} has different columns from table 0: {diff}")
    return {n: np.concatenate([c[n] for c in cols]) for n in names}


def _group_seed(seed: int, policy: str, scenario: str) -> np.random.SeedSequence:
    return np.random.SeedSequence(
        [seed, zlib.crc32(policy.encode()), zlib.crc32(scenario.encode())]
    )


def bootstrap_means(
    values: np.ndarray,
    valid: np.ndarray,
    *,
    resamples: int,
    level: float,
    rng: np.random.Generator,
    max_block: int = 4_000_000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Means of the columns of ``values`` over their ``valid`` rows, with bootstrap intervals.

    ``values`` and ``valid`` are (n, m). Rows are resampled with replacement ``resamples`` times
    (the same resample for every column, so ratio means over a subset stay paired); in each
    resample a column's mean is sum(w * x * valid) / sum(w * valid) with w the resample counts.
    Returns (mean, ci_lo, ci_hi), each of length m, NaN where a column has no valid row. The
    interval is the percentile interval at ``level``; resamples without a valid row are skipped.
    """
    values = np.asarray(values, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool) & np.isfinite(values)
    n, m = values.shape
    x0 = np.where(valid, values, 0.0)
    vf = valid.astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = x0.sum(axis=0) / vf.sum(axis=0)
    if n == 0:
        nan = np.full(m, np.nan)
        return nan, nan.copy(), nan.copy()
    block = max(1, max_block // n)
    means = np.empty((resamples, m))
    for b0 in range(0, resamples, block):
        b = min(block, resamples - b0)
        idx = rng.integers(0, n, size=(b, n))
        flat = (np.arange(b)[:, None] * n + idx).ravel()
        w = np.bincount(flat, minlength=b * n).reshape(b, n).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            means[b0 : b0 + b] = (w @ x0) / (w @ vf)
    alpha = (1.0 - level) / 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanpercentile(means, [100 * alpha, 100 * (1 - alpha)], axis=0)
    return mean, lo, hi


def summarize(
    episodes: Any, *, kind: int | None = 0, cfg: MetricsConfig | None = None
) -> dict[str, np.ndarray]:
    """Per (policy, scenario): counts, outcome rates and comfort metrics with bootstrap CIs.

    ``episodes`` are :func:`episode_metrics` columns, optionally with ``policy`` and ``scenario``
    string columns (see :func:`with_labels`; missing labels are ""). Only episodes of ``kind``
    (None: all) with a known outcome count as attempts. One entry per group, in order of first
    appearance. Columns: ``policy``, ``scenario``, ``n_attempted``, ``n_completed``,
    ``n_unfinished``; each rate of :data:`ATTEMPT_RATES` over attempts and
    ``iso11270_comfort_rate`` over completed; ``<metric>_mean`` for each of
    :data:`COMPLETED_MEAN_METRICS` over completed; every rate and mean with ``_ci_lo`` and
    ``_ci_hi``; ``<metric>_p95`` for each of :data:`P95_METRICS` over completed. The bootstrap is
    seeded per group from ``cfg.bootstrap_seed`` and the group's labels, so a group's intervals
    do not depend on which other groups are summarised.
    """
    cfg = cfg or MetricsConfig()
    columns = as_columns(episodes)
    _require(columns, ("outcome", "kind", *COMPLETED_MEAN_METRICS), "episode metrics")
    n = _n_rows(columns)
    policy = columns["policy"].astype(str) if "policy" in columns else np.full(n, "")
    scenario = columns["scenario"].astype(str) if "scenario" in columns else np.full(n, "")
    outcome = columns["outcome"].astype(str)
    in_kind = np.ones(n, dtype=bool) if kind is None else columns["kind"] == kind

    pairs = np.char.add(np.char.add(policy, "\x00"), scenario) if n else np.zeros(0, dtype=str)
    _, first_idx = np.unique(pairs, return_index=True)
    groups = [(str(policy[i]), str(scenario[i])) for i in sorted(first_idx)]

    booleans = {
        "completed": outcome == "completed",
        "aborted": outcome == "aborted",
        "truncated": outcome == "truncated",
        "collided": outcome == "collided",
    }
    within = (
        np.asarray(columns["completed_within_5s"], dtype=bool)
        if "completed_within_5s" in columns
        else booleans["completed"]
        & (np.asarray(columns["duration_s"]) <= cfg.lane_change_time_max_s + 1e-9)
    )
    booleans["completed_within_5s"] = within
    comfort = (
        np.asarray(columns["iso11270_comfort"], dtype=bool)
        if "iso11270_comfort" in columns
        else (np.asarray(columns["peak_lat_accel_mps2"]) <= cfg.comfort_lat_accel_max_mps2)
        & (np.asarray(columns["peak_lat_jerk_mps3"]) <= cfg.comfort_lat_jerk_max_mps3)
    )

    # Column layout of the bootstrap matrix: rates over attempts, then means over completed.
    names = [*ATTEMPT_RATES, "iso11270_comfort_rate"] + [
        f"{m}_mean" for m in COMPLETED_MEAN_METRICS
    ]
    out: dict[str, list[Any]] = {
        "policy": [],
        "scenario": [],
        "n_attempted": [],
        "n_completed": [],
        "n_unfinished": [],
    }
    for name in names:
        out[name], out[f"{name}_ci_lo"], out[f"{name}_ci_hi"] = [], [], []
    for m in P95_METRICS:
        out[f"{m}_p95"] = []

    for pol, scen in groups:
        member = (policy == pol) & (scenario == scen) & in_kind
        attempt = member & (outcome != "unfinished")
        done = booleans["completed"][attempt]
        vals = [booleans[b][attempt].astype(np.float64) for b in ATTEMPT_RATES.values()]
        vals.append(comfort[attempt].astype(np.float64))
        vals += [np.asarray(columns[m], dtype=np.float64)[attempt] for m in COMPLETED_MEAN_METRICS]
        n_att = int(attempt.sum())
        x = np.stack(vals, axis=1) if n_att else np.zeros((0, len(names)))
        valid = np.ones_like(x, dtype=bool)
        valid[:, len(ATTEMPT_RATES) :] = done[:, None]
        rng = np.random.default_rng(_group_seed(cfg.bootstrap_seed, pol, scen))
        mean, lo, hi = bootstrap_means(
            x, valid, resamples=cfg.bootstrap_resamples, level=cfg.ci_level, rng=rng
        )
        out["policy"].append(pol)
        out["scenario"].append(scen)
        out["n_attempted"].append(n_att)
        out["n_completed"].append(int(done.sum()))
        out["n_unfinished"].append(int((member & (outcome == "unfinished")).sum()))
        for j, name in enumerate(names):
            out[name].append(mean[j])
            out[f"{name}_ci_lo"].append(lo[j])
            out[f"{name}_ci_hi"].append(hi[j])
        for m in P95_METRICS:
            v = np.asarray(columns[m], dtype=np.float64)[attempt][done]
            v = v[np.isfinite(v)]
            out[f"{m}_p95"].append(float(np.percentile(v, 95)) if v.size else np.nan)

    result: dict[str, np.ndarray] = {}
    for k, v in out.items():
        if k in ("policy", "scenario"):
            result[k] = np.asarray(v, dtype=str)
        elif k.startswith("n_"):
            result[k] = np.asarray(v, dtype=np.int64)
        else:
            result[k] = np.asarray(v, dtype=np.float64)
    return result
