"""Vehicle kinematics per step, as pure functions (dt = 0.1 s by default in the scenario).

Longitudinal: ballistic update, v' = max(v + a·dt, 0) and the distance travelled
v·dt + a·dt²/2, or v²/(−2a) when the vehicle stops within the step — speed never negative and
no motion backwards.

Lateral (Frenet, along the road of curvature κ): the action is the yaw acceleration a_yaw,
    ω' = ω + a_yaw·dt,  θ' = θ + (ω' − κ·ṡ)·dt,  d' = d + Δ·sin θ',  s' = s + Δ·cos θ'/(1 − κ·d),
with Δ the distance travelled and ṡ = Δ·cos θ / ((1 − κ·d)·dt) the progress along the road
(semi-implicit Euler: each quantity uses the already updated one before it).
"""

from __future__ import annotations

import numpy as np


def ballistic_step(
    speed_mps: np.ndarray, accel_mps2: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """New speed [m/s] and distance travelled [m] over one step of constant acceleration."""
    speed_new = speed_mps + accel_mps2 * dt_s
    stops = speed_new < 0.0
    distance = np.where(
        stops,
        speed_mps**2 / np.maximum(-2.0 * accel_mps2, 1e-9),
        0.5 * (speed_mps + np.maximum(speed_new, 0.0)) * dt_s,
    )
    return np.maximum(speed_new, 0.0), distance


def lateral_step(
    distance_m: np.ndarray,
    d_m: np.ndarray,
    heading_rad: np.ndarray,
    yaw_rate_radps: np.ndarray,
    yaw_accel_radps2: np.ndarray,
    curvature_1pm: np.ndarray,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(yaw rate, heading, d, ds) after one step of the lateral kinematics (module docstring)."""
    metric = 1.0 - curvature_1pm * d_m
    yaw_rate = yaw_rate_radps + yaw_accel_radps2 * dt_s
    progress = distance_m * np.cos(heading_rad) / metric
    heading = heading_rad + yaw_rate * dt_s - curvature_1pm * progress
    d = d_m + distance_m * np.sin(heading)
    ds = distance_m * np.cos(heading) / metric
    return yaw_rate, heading, d, ds
