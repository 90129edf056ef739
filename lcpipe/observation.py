"""Observation specs: a named list of raw agent fields stacked into the policy's input.

The simulator logs raw per-agent fields (see ``AGENT_STATE_FIELDS``); an observation is built from
them by a named spec, so one dataset serves several specs. ``paper`` is the state of Wang, Chan and
de La Fortelle (2018), eq. (2): s = (v, a, x, y, θ, target lane id, lane width, curvature). With the
yaw acceleration as the action this state is not Markov (the yaw rate is hidden), so ``extended``
adds the yaw rate and the signed lateral deviation to the target-lane centre.

θ is the heading relative to the lane direction (identical to the world yaw on the paper's straight
road, and meaningful on a curved one).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from lcpipe.errors import ConfigError

#: Raw per-agent state fields logged every step, with their units.
AGENT_STATE_FIELDS: dict[str, str] = {
    "speed_mps": "speed v [m/s]",
    "accel_mps2": "longitudinal acceleration a [m/s^2]",
    "x_m": "world x of the vehicle centre [m]",
    "y_m": "world y of the vehicle centre [m]",
    "s_m": "arc length along the road [m]",
    "d_m": "lateral offset from the road's right edge, positive to the left [m]",
    "heading_rad": "heading relative to the lane direction θ [rad]",
    "yaw_rad": "world yaw [rad]",
    "yaw_rate_radps": "yaw rate ω [rad/s]",
    "target_lane": "target lane id (0 = rightmost)",
    "origin_lane": "lane the manoeuvre started from",
    "lane_width_m": "lane width w [m]",
    "curvature_1pm": "road curvature c at the vehicle [1/m]",
    "lateral_deviation_m": "target-lane centre minus d, signed [m]",
    "initial_lateral_deviation_m": "lateral deviation when the manoeuvre began [m]",
    "elapsed_s": "time since the manoeuvre began [s]",
}

OBSERVATION_SPECS: dict[str, tuple[str, ...]] = {
    "paper": (
        "speed_mps",
        "accel_mps2",
        "x_m",
        "y_m",
        "heading_rad",
        "target_lane",
        "lane_width_m",
        "curvature_1pm",
    ),
    "extended": (
        "speed_mps",
        "accel_mps2",
        "x_m",
        "y_m",
        "heading_rad",
        "target_lane",
        "lane_width_m",
        "curvature_1pm",
        "yaw_rate_radps",
        "lateral_deviation_m",
    ),
}


def spec_fields(spec: str) -> tuple[str, ...]:
    """The field names of a named observation spec."""
    try:
        return OBSERVATION_SPECS[spec]
    except KeyError:
        known = ", ".join(OBSERVATION_SPECS)
        raise ConfigError(f"observation spec {spec!r} is unknown (known: {known})") from None


def build_observation(fields: Mapping[str, np.ndarray], spec: str) -> np.ndarray:
    """Stack the spec's fields into an (n, dim) float32 array, in the spec's order."""
    names = spec_fields(spec)
    missing = [n for n in names if n not in fields]
    if missing:
        raise ConfigError(f"observation spec {spec!r} needs fields not present: {missing}")
    rows = len(fields[names[0]])
    obs = np.empty((rows, len(names)), dtype=np.float32)
    for column, name in zip(obs.T, names, strict=True):
        if len(fields[name]) != rows:
            raise ValueError(f"field {name!r} has {len(fields[name])} rows, {names[0]!r} {rows}")
        column[:] = fields[name]
    return obs
