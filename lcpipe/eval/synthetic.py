"""Synthetic agent rows of a lane change with a known lateral profile, for tests and sanity checks.

The vehicle drives a straight road at constant speed v while its lateral offset follows a given
profile d(t) with known derivatives. Kinematics are exact: the heading to the lane is
theta = asin(d'/v), the yaw rate omega = d''/(v cos theta) and the yaw acceleration
omega' = (d''' + v omega^2 sin theta)/(v cos theta). Rows follow the ``/agents`` convention: rows
0..N-1 are the states where actions 0..N-1 were taken, row N (``final``) the state after the last
action, with action and rewards 0. Rewards follow eqs. (3)-(5) with the default weights: the
action's yaw acceleration for r_acce, and the yaw rate and lateral deviation of the state the
action led to for r_rate and r_time (a convention of this generator).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from lcpipe.errors import DataFormatError

Profile = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def quintic_profile(
    t: np.ndarray, times_s: Sequence[float], positions_m: Sequence[float]
) -> Profile:
    """Piecewise rest-to-rest quintic through the knots: d, d', d'', d''' at times ``t``.

    Between knots k and k+1 the offset is d_k + (d_{k+1} - d_k)(10u^3 - 15u^4 + 6u^5) with
    u = (t - t_k)/(t_{k+1} - t_k), so velocity and acceleration are zero at every knot. Before the
    first knot and after the last the offset is held.
    """
    t = np.asarray(t, dtype=np.float64)
    tk = np.asarray(times_s, dtype=np.float64)
    dk = np.asarray(positions_m, dtype=np.float64)
    if len(tk) < 2 or len(tk) != len(dk) or np.any(np.diff(tk) <= 0):
        raise DataFormatError("quintic_profile: need >= 2 increasing knot times, one per position")
    seg = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
    T = tk[seg + 1] - tk[seg]
    D = dk[seg + 1] - dk[seg]
    u = np.clip((t - tk[seg]) / T, 0.0, 1.0)
    inside = (t >= tk[0]) & (t <= tk[-1])
    d = dk[seg] + D * (10 * u**3 - 15 * u**4 + 6 * u**5)
    d1 = np.where(inside, D / T * (30 * u**2 - 60 * u**3 + 30 * u**4), 0.0)
    d2 = np.where(inside, D / T**2 * (60 * u - 180 * u**2 + 120 * u**3), 0.0)
    d3 = np.where(inside, D / T**3 * (60 - 360 * u + 360 * u**2), 0.0)
    return d, d1, d2, d3


def lane_change_rows(
    profile: Profile,
    *,
    dt_s: float = 0.1,
    speed_mps: float = 25.0,
    lane_width_m: float = 3.75,
    origin_lane: int = 0,
    target_lane: int = 1,
    outcome: str = "completed",
    episode_id: int = 0,
    vehicle_id: int = 0,
    world: int = 0,
    kind: int = 0,
    start_step: int = 0,
    s0_m: float = 100.0,
    w_acce: float = 1.0,
    w_rate: float = 1.0,
    w_time: float = 0.05,
    flags_on_final: bool = True,
) -> dict[str, np.ndarray]:
    """Agent rows of one episode whose lateral offset d follows ``profile`` sampled every dt.

    ``profile`` is (d, d', d'', d''') sampled at t = 0, dt, ..., N dt (see :func:`quintic_profile`).
    ``outcome`` is one of completed, collided, aborted, truncated (outcome flags, and a ``final``
    row) or unfinished (no flags, no final row: the log ended mid-manoeuvre). The flags go on the
    final row as lcpipe.sim logs them, or on the last action row with ``flags_on_final=False``.
    """
    d, d1, d2, d3 = (np.asarray(p, dtype=np.float64) for p in profile)
    n = len(d)
    if n < 1:
        raise DataFormatError("lane_change_rows: the profile needs at least one sample")
    v = float(speed_mps)
    t = np.arange(n) * dt_s
    sin_th = np.clip(d1 / v, -1.0, 1.0)
    theta = np.arcsin(sin_th)
    cos_th = np.cos(theta)
    omega = d2 / (v * cos_th)
    omega_dot = (d3 + v * omega**2 * sin_th) / (v * cos_th)
    centre = (target_lane + 0.5) * lane_width_m
    dev = centre - d
    final = np.zeros(n, dtype=bool)
    if outcome != "unfinished":
        final[-1] = True
    action = np.where(final, 0.0, omega_dot)
    nxt = np.minimum(np.arange(n) + 1, n - 1)
    r_acce = np.where(final, 0.0, -w_acce * np.abs(action))
    r_rate = np.where(final, 0.0, -w_rate * np.abs(omega[nxt]))
    r_time = np.where(final, 0.0, -w_time * np.abs(dev[nxt]))
    flags = {
        name: np.zeros(n, dtype=bool) for name in ("terminated", "truncated", "aborted", "collided")
    }
    last_action = (n - 1 if flags_on_final else n - 2) if outcome != "unfinished" else None
    if last_action is not None and last_action >= 0:
        if outcome == "completed":
            flags["terminated"][last_action] = True
        elif outcome == "collided":
            flags["terminated"][last_action] = True
            flags["collided"][last_action] = True
        elif outcome == "aborted":
            flags["aborted"][last_action] = True
        elif outcome == "truncated":
            flags["truncated"][last_action] = True
        else:
            raise DataFormatError(f"lane_change_rows: unknown outcome {outcome!r}")
    ds = v * cos_th
    s = s0_m + np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * dt_s)])
    return {
        "step": np.arange(start_step, start_step + n, dtype=np.int64),
        "time_s": (start_step + np.arange(n)) * dt_s,
        "world": np.full(n, world, dtype=np.uint32),
        "vehicle_id": np.full(n, vehicle_id, dtype=np.uint64),
        "episode_id": np.full(n, episode_id, dtype=np.uint64),
        "step_index": np.arange(n, dtype=np.uint32),
        "kind": np.full(n, kind, dtype=np.uint8),
        "final": final,
        "speed_mps": np.full(n, v),
        "accel_mps2": np.zeros(n),
        "x_m": s.copy(),
        "y_m": d.copy(),
        "s_m": s,
        "d_m": d,
        "heading_rad": theta,
        "yaw_rad": theta.copy(),
        "yaw_rate_radps": omega,
        "lane_width_m": np.full(n, lane_width_m),
        "curvature_1pm": np.zeros(n),
        "lateral_deviation_m": dev,
        "initial_lateral_deviation_m": np.full(n, dev[0]),
        "elapsed_s": t,
        "target_lane": np.full(n, target_lane, dtype=np.int64),
        "origin_lane": np.full(n, origin_lane, dtype=np.int64),
        "action_yaw_accel_radps2": action,
        "r_acce": r_acce,
        "r_rate": r_rate,
        "r_time": r_time,
        **flags,
    }


def quintic_lane_change(
    duration_s: float,
    *,
    dt_s: float = 0.1,
    speed_mps: float = 25.0,
    lane_width_m: float = 3.75,
    overshoot_m: float = 0.0,
    settle_s: float = 1.0,
    **kwargs: object,
) -> dict[str, np.ndarray]:
    """Rows of a rest-to-rest quintic change from lane 0's centre to lane 1's in ``duration_s``.

    With ``overshoot_m`` > 0 the first quintic goes ``overshoot_m`` past the target centre in
    ``duration_s - settle_s`` and a second one settles back onto it in ``settle_s``. Further
    keyword arguments go to :func:`lane_change_rows`.
    """
    n_actions = round(duration_s / dt_s)
    t = np.arange(n_actions + 1) * dt_s
    d0, d1 = 0.5 * lane_width_m, 1.5 * lane_width_m
    if overshoot_m > 0:
        knots = (0.0, duration_s - settle_s, duration_s)
        profile = quintic_profile(t, knots, (d0, d1 + overshoot_m, d1))
    else:
        profile = quintic_profile(t, (0.0, duration_s), (d0, d1))
    return lane_change_rows(
        profile, dt_s=dt_s, speed_mps=speed_mps, lane_width_m=lane_width_m, **kwargs
    )
