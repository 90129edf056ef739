"""Gap acceptance for a lane change (paper §3.1), as a pure function of arrays.

A target-lane gap is accepted when it can absorb the speed differences within the allowed maximum
acceleration/deceleration and still keeps a minimum safe distance at the current speed:

    leader:   g_lead   ≥ g_min + v·T_safe   + max(0, v − v_lead)² / (2·b_max)
    follower: g_follow ≥ g_min + v_f·T_safe + max(0, v_f − v)²  / (2·a_max)

The first term pair is the safe distance at the current speed; the last term is the distance that
closes while the speed difference is absorbed — the ego braking at b_max toward a slower leader,
or accelerating at a_max away from a faster follower. Gaps are bumper to bumper; a missing
neighbour is an infinite gap. The same check runs every step of a manoeuvre; failing it aborts.
"""

from __future__ import annotations

import numpy as np

from lcpipe.config import LaneChangeConfig


def gap_acceptable(
    speed_mps: np.ndarray,
    lead_gap_m: np.ndarray,
    lead_speed_mps: np.ndarray,
    follow_gap_m: np.ndarray,
    follow_speed_mps: np.ndarray,
    *,
    max_accel_mps2: float,
    max_decel_mps2: float,
    time_headway_s: float,
    min_gap_m: float,
) -> np.ndarray:
    """Boolean array: is each vehicle's target-lane gap acceptable (see module docstring)?"""
    v = np.asarray(speed_mps, dtype=np.float64)
    closing_lead = np.maximum(v - lead_speed_mps, 0.0)
    closing_follow = np.maximum(follow_speed_mps - v, 0.0)
    need_lead = min_gap_m + v * time_headway_s + closing_lead**2 / (2.0 * max_decel_mps2)
    need_follow = (
        min_gap_m
        + np.asarray(follow_speed_mps) * time_headway_s
        + closing_follow**2 / (2.0 * max_accel_mps2)
    )
    lead_ok = ~np.isfinite(lead_gap_m) | (lead_gap_m >= need_lead)
    follow_ok = ~np.isfinite(follow_gap_m) | (follow_gap_m >= need_follow)
    return lead_ok & follow_ok


def gap_params(cfg: LaneChangeConfig) -> dict[str, float]:
    """Keyword arguments of :func:`gap_acceptable` from the config section."""
    return {
        "max_accel_mps2": cfg.gap_max_accel_mps2,
        "max_decel_mps2": cfg.gap_max_decel_mps2,
        "time_headway_s": cfg.gap_time_headway_s,
        "min_gap_m": cfg.gap_min_m,
    }
