"""Intelligent Driver Model (Treiber, Hennecke, Helbing 2000) and IDM+, as pure functions.

IDM:   a = a_max · [1 − (v/v0)^δ − (s*(v, Δv)/s)²]
IDM+:  a = a_max · min(1 − (v/v0)^δ, 1 − (s*(v, Δv)/s)²)      (Schakel, Knoop, van Arem 2010)
with the desired gap s*(v, Δv) = s0 + max(0, v·T + v·Δv / (2·√(a_max·b))), Δv = v − v_leader.

The paper modifies the IDM because "vehicles may travel at a relatively slow speed under moderate
traffic conditions due to the safety constraints inherited in the equation": in the plain IDM the
free-road and interaction terms are summed, so a follower at a comfortable gap still drives well
below its desired speed (its equilibrium gap (s0 + vT)/√(1 − (v/v0)^δ) diverges as v → v0). IDM+
takes the minimum of the two terms instead, which gives the equilibrium gap s0 + vT below v0 and
lets vehicles in moderate traffic travel at their desired speed; its capacity and stability match
empirical motorway data. That is the variant used by default (``idm.model = "idm_plus"``); the
plain IDM stays available (``"idm"``) for comparisons.
"""

from __future__ import annotations

import numpy as np

from lcpipe.config import IdmConfig


def desired_gap_m(
    speed_mps: np.ndarray,
    approach_speed_mps: np.ndarray,
    *,
    time_headway_s: float,
    min_gap_m: float,
    accel_max_mps2: float,
    decel_comfort_mps2: float,
) -> np.ndarray:
    """IDM desired gap s*(v, Δv) = s0 + max(0, v·T + v·Δv/(2√(ab))) [m]; Δv = v − v_leader."""
    dynamic = speed_mps * time_headway_s + speed_mps * approach_speed_mps / (
        2.0 * np.sqrt(accel_max_mps2 * decel_comfort_mps2)
    )
    return min_gap_m + np.maximum(dynamic, 0.0)


def idm_acceleration(
    speed_mps: np.ndarray,
    gap_m: np.ndarray,
    leader_speed_mps: np.ndarray,
    desired_speed_mps: np.ndarray,
    *,
    accel_max_mps2: float,
    decel_comfort_mps2: float,
    time_headway_s: float,
    min_gap_m: float,
    accel_exponent: float = 4.0,
    model: str = "idm_plus",
    decel_max_mps2: float = np.inf,
) -> np.ndarray:
    """Acceleration [m/s²] of IDM or IDM+ (see module docstring) for arrays of vehicles.

    ``gap_m`` is the bumper-to-bumper gap to the leader (``inf`` without one; the leader speed is
    then ignored). The result is clipped to ``-decel_max_mps2``, the physical braking limit.
    """
    v = np.asarray(speed_mps, dtype=np.float64)
    ratio = v / desired_speed_mps
    if accel_exponent == 4.0:  # the usual δ; two squarings are much cheaper than pow
        ratio = ratio * ratio
        free = 1.0 - ratio * ratio
    else:
        free = 1.0 - ratio**accel_exponent
    s_star = desired_gap_m(
        v,
        v - leader_speed_mps,
        time_headway_s=time_headway_s,
        min_gap_m=min_gap_m,
        accel_max_mps2=accel_max_mps2,
        decel_comfort_mps2=decel_comfort_mps2,
    )
    # An infinite gap (no leader) gives s*/gap = 0: no interaction.
    interaction = s_star / np.maximum(gap_m, 1e-3)
    interaction *= interaction
    if model == "idm":
        accel = accel_max_mps2 * (free - interaction)
    elif model == "idm_plus":
        accel = accel_max_mps2 * np.minimum(free, 1.0 - interaction)
    else:
        raise ValueError(f"unknown car-following model {model!r} (use 'idm' or 'idm_plus')")
    return np.maximum(accel, -decel_max_mps2)


def equilibrium_gap_m(
    speed_mps: np.ndarray,
    desired_speed_mps: np.ndarray,
    *,
    time_headway_s: float,
    min_gap_m: float,
    accel_exponent: float = 4.0,
    model: str = "idm_plus",
) -> np.ndarray:
    """Steady-state gap behind a leader at the same speed v < v0 [m].

    IDM: s_e(v) = (s0 + vT)/√(1 − (v/v0)^δ);  IDM+: s_e(v) = s0 + vT.
    """
    base = min_gap_m + np.asarray(speed_mps) * time_headway_s
    if model == "idm_plus":
        return base
    return base / np.sqrt(1.0 - (np.asarray(speed_mps) / desired_speed_mps) ** accel_exponent)


def idm_params(cfg: IdmConfig) -> dict[str, float | str]:
    """Keyword arguments of :func:`idm_acceleration` from the config section."""
    return {
        "accel_max_mps2": cfg.accel_max_mps2,
        "decel_comfort_mps2": cfg.decel_comfort_mps2,
        "time_headway_s": cfg.time_headway_s,
        "min_gap_m": cfg.min_gap_m,
        "accel_exponent": cfg.accel_exponent,
        "model": cfg.model,
        "decel_max_mps2": cfg.decel_max_mps2,
    }
