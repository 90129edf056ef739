"""Leaders and followers per lane from one sort by (world, lane, s) — no all-pairs search.

Every vehicle has an entry in each lane its footprint touches: the lane of its centre and, while
it straddles a boundary, the adjacent lane too — so a vehicle partly in a lane is seen as a leader
by that lane's followers. Entries are sorted by the key (world·n_lanes + lane)·span + s; the
leader of a query point is the next entry with the same (world, lane), the follower the previous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcpipe.sim.arrays import clamp


def footprint_lanes(
    d_m: np.ndarray, lane_width_m: float, vehicle_width_m: float, n_lanes: int
) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest lane a footprint of the given width touches (heading ignored)."""
    half = 0.5 * vehicle_width_m
    lo = clamp(np.floor((d_m - half) / lane_width_m), 0, n_lanes - 1).astype(np.int64)
    hi = clamp(np.floor((d_m + half) / lane_width_m), 0, n_lanes - 1).astype(np.int64)
    return lo, hi


@dataclass
class LaneIndex:
    """Sorted lane entries of every vehicle of every world, for leader/follower queries."""

    keys: np.ndarray  # sorted float64 keys
    vehicle: np.ndarray  # vehicle index of each sorted entry
    primary_position: np.ndarray  # sorted position of each vehicle's lowest-lane entry
    n_lanes: int
    span_m: float

    @classmethod
    def build(
        cls,
        world: np.ndarray,
        s_m: np.ndarray,
        d_m: np.ndarray,
        *,
        n_lanes: int,
        lane_width_m: float,
        vehicle_width_m: float,
        road_length_m: float,
    ) -> LaneIndex:
        span_m = road_length_m + 2000.0
        lo, hi = footprint_lanes(d_m, lane_width_m, vehicle_width_m, n_lanes)
        straddling = np.flatnonzero(hi != lo)
        index = np.concatenate([np.arange(len(s_m)), straddling])
        lanes = np.concatenate([lo, hi[straddling]])
        keys = _key(world[index], lanes, s_m[index], n_lanes, span_m)
        # Stable sort (timsort): near-linear when the vehicles are stored almost in key order,
        # which ``primary_order`` lets the caller keep from one step to the next.
        order = np.argsort(keys, kind="stable")
        position = np.empty(len(order), dtype=np.int64)
        position[order] = np.arange(len(order))
        return cls(keys[order], index[order], position[: len(s_m)], n_lanes, span_m)

    def primary_order(self) -> np.ndarray:
        """Vehicle indices sorted by (world, lowest footprint lane, s)."""
        return self.vehicle[np.sort(self.primary_position)]

    def primary_leader(self) -> np.ndarray:
        """Leader of every vehicle in its lowest footprint lane (its lane when lane keeping),
        read off the sorted entries without a search; -1 when none."""
        nxt = self.primary_position + 1
        valid = nxt < len(self.keys)
        nxt_c = np.minimum(nxt, max(len(self.keys) - 1, 0))
        group = np.floor(self.keys / self.span_m)
        valid &= group[nxt_c] == group[self.primary_position]
        return np.where(valid, self.vehicle[nxt_c], -1)

    def _query(
        self, world: np.ndarray, lane: np.ndarray, s_m: np.ndarray, ahead: bool
    ) -> np.ndarray:
        keys = _key(world, lane, s_m, self.n_lanes, self.span_m)
        group = world.astype(np.int64) * self.n_lanes + lane
        if ahead:
            j = np.searchsorted(self.keys, keys, side="right")
        else:
            j = np.searchsorted(self.keys, keys, side="left") - 1
        valid = (j >= 0) & (j < len(self.keys))
        jc = clamp(j, 0, max(len(self.keys) - 1, 0))
        if len(self.keys):
            valid &= np.floor(self.keys[jc] / self.span_m).astype(np.int64) == group
        out = np.full(len(keys), -1, dtype=np.int64)
        out[valid] = self.vehicle[jc[valid]]
        return out

    def leader(self, world: np.ndarray, lane: np.ndarray, s_m: np.ndarray) -> np.ndarray:
        """Index of the nearest vehicle strictly ahead of s in (world, lane), or -1."""
        return self._query(world, lane, s_m, ahead=True)

    def follower(self, world: np.ndarray, lane: np.ndarray, s_m: np.ndarray) -> np.ndarray:
        """Index of the nearest vehicle strictly behind s in (world, lane), or -1."""
        return self._query(world, lane, s_m, ahead=False)

    def adjacent_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(follower, leader) vehicle indices of consecutive entries in the same (world, lane)."""
        group = np.floor(self.keys / self.span_m)
        same = group[1:] == group[:-1]
        same &= self.vehicle[1:] != self.vehicle[:-1]
        return self.vehicle[:-1][same], self.vehicle[1:][same]


def _key(
    world: np.ndarray, lane: np.ndarray, s_m: np.ndarray, n_lanes: int, span_m: float
) -> np.ndarray:
    group = world.astype(np.int64) * n_lanes + lane
    return group * span_m + (np.asarray(s_m, dtype=np.float64) + 1000.0)


def gap_to(
    index: np.ndarray, s_m: np.ndarray, own_s_m: np.ndarray, length_m: float, ahead: bool
) -> np.ndarray:
    """Bumper-to-bumper gap [m] to the vehicles ``index`` (-1 → inf) from positions ``own_s_m``."""
    found = index >= 0
    gap = np.full(len(index), np.inf)
    other = s_m[index[found]]
    gap[found] = (other - own_s_m[found]) if ahead else (own_s_m[found] - other)
    gap[found] -= length_m
    return gap


def value_of(index: np.ndarray, values: np.ndarray, missing: float) -> np.ndarray:
    """``values[index]`` where a vehicle was found, ``missing`` where the index is -1."""
    found = index >= 0
    out = np.full(len(index), missing, dtype=np.float64)
    out[found] = values[index[found]]
    return out
