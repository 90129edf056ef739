"""Road geometry: a reference line with a piecewise-constant curvature profile, Frenet ↔ world.

The reference line is the road's right edge; ``d`` is the lateral offset from it, positive to the
left, so lane ``k`` (0 = rightmost) has its centre at ``d = (k + 0.5)·w``. The line is straight
except for constant-radius arcs (no clothoids). World coordinates are derived for logs and plots:
x = x_r(s) − d·sin ψ_r(s), y = y_r(s) + d·cos ψ_r(s), yaw = ψ_r(s) + θ.
"""

from __future__ import annotations

import numpy as np

from lcpipe.config import RoadConfig
from lcpipe.errors import ConfigError
from lcpipe.sim.arrays import clamp

_GRID_STEP_M = 0.25


class Road:
    """Curvature κ(s) and the reference line sampled on a fine grid for Frenet → world."""

    def __init__(self, cfg: RoadConfig) -> None:
        self.n_lanes = cfg.n_lanes
        self.length_m = cfg.length_m
        self.lane_width_m = cfg.lane_width_m
        self.straight = len(cfg.curves) == 0
        bounds, kappas = _curvature_breakpoints(cfg)
        self._bounds_m = bounds
        self._kappa_1pm = kappas
        if not self.straight:
            self._grid_s = np.arange(0.0, cfg.length_m + 200.0, _GRID_STEP_M)
            k_mid = self.curvature_1pm(self._grid_s[:-1] + 0.5 * _GRID_STEP_M)
            psi = np.concatenate([[0.0], np.cumsum(k_mid * _GRID_STEP_M)])
            psi_mid = 0.5 * (psi[:-1] + psi[1:])
            self._grid_psi = psi
            self._grid_x = np.concatenate([[0.0], np.cumsum(np.cos(psi_mid) * _GRID_STEP_M)])
            self._grid_y = np.concatenate([[0.0], np.cumsum(np.sin(psi_mid) * _GRID_STEP_M)])

    def lane_center_m(self, lane: np.ndarray) -> np.ndarray:
        """Lateral offset d of a lane's centre line [m]."""
        return (np.asarray(lane, dtype=np.float64) + 0.5) * self.lane_width_m

    def lane_of(self, d_m: np.ndarray) -> np.ndarray:
        """Lane whose area contains the lateral offset d (clipped to the road)."""
        lane = np.floor(np.asarray(d_m) / self.lane_width_m).astype(np.int64)
        return clamp(lane, 0, self.n_lanes - 1)

    def curvature_1pm(self, s_m: np.ndarray) -> np.ndarray:
        """Road curvature κ(s) [1/m]; positive turns left."""
        if self.straight:
            return np.zeros(np.shape(s_m))
        return self._kappa_1pm[np.searchsorted(self._bounds_m, s_m, side="right")]

    def to_world(
        self, s_m: np.ndarray, d_m: np.ndarray, heading_rad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World (x, y, yaw) of Frenet (s, d, heading relative to the lane)."""
        if self.straight:
            return (
                np.array(s_m, dtype=np.float64),
                np.array(d_m, dtype=np.float64),
                np.array(heading_rad, dtype=np.float64),
            )
        psi = np.interp(s_m, self._grid_s, self._grid_psi)
        x = np.interp(s_m, self._grid_s, self._grid_x) - d_m * np.sin(psi)
        y = np.interp(s_m, self._grid_s, self._grid_y) + d_m * np.cos(psi)
        return x, y, psi + heading_rad

    def lane_lines_world(self, step_m: float = 5.0) -> list[tuple[np.ndarray, np.ndarray]]:
        """World polylines of the road edges and lane boundaries, for plots and scene exports."""
        s = np.arange(0.0, self.length_m + step_m, step_m)
        lines = []
        for k in range(self.n_lanes + 1):
            x, y, _ = self.to_world(s, np.full_like(s, k * self.lane_width_m), np.zeros_like(s))
            lines.append((x, y))
        return lines


def _curvature_breakpoints(cfg: RoadConfig) -> tuple[np.ndarray, np.ndarray]:
    """Sorted arc-length breakpoints and the curvature on each interval (len = breakpoints + 1)."""
    curves = sorted(cfg.curves, key=lambda c: c.start_m)
    bounds: list[float] = []
    kappas: list[float] = [0.0]
    end_prev = 0.0
    for i, c in enumerate(curves):
        if c.start_m < end_prev:
            raise ConfigError(
                f"road.curves[{i}].start_m = {c.start_m}: overlaps the previous curve"
                f" (which ends at {end_prev} m)"
            )
        if c.radius_m == 0.0:
            raise ConfigError(f"road.curves[{i}].radius_m = 0: a radius must be non-zero")
        min_radius_m = cfg.n_lanes * cfg.lane_width_m
        if abs(c.radius_m) <= min_radius_m:
            raise ConfigError(
                f"road.curves[{i}].radius_m = {c.radius_m}: must exceed the road width"
                f" ({min_radius_m} m)"
            )
        bounds += [c.start_m, c.start_m + c.length_m]
        kappas += [1.0 / c.radius_m, 0.0]
        end_prev = c.start_m + c.length_m
    return np.asarray(bounds, dtype=np.float64), np.asarray(kappas, dtype=np.float64)
