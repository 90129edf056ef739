"""Leaders and followers per lane from one sort by (world, lane, s) — no all-pairs search.

Every vehicle has an entry in each lane its footprint touches: the lane of its centre and, while
it straddles a boundary, the adjacent lane too — so a vehicle partly in a lane is seen as a leader
by that lane's followers. Entries are sorted by the key (world·n_lanes + lane)·span + s; the
leader of a query point is the next entry with the same (world, lane), the follower the previous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcpipe.sim.arrays import clamp, indices


def footprint_lanes(
    d_m: np.ndarray, lane_width_m: float, vehicle_width_m: float, n_lanes: int
) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest lane a footprint of the given width touches (heading ignored)."""
    half = 0.5 * vehicle_width_m
    edges_m = d_m + np.array([[-half], [half]])  # right and left edge of each footprint
    lo, hi = clamp(np.floor(edges_m / lane_width_m), 0, n_lanes - 1).astype(np.int64)
    return lo, hi


@dataclass
class LaneIndex:
    """Sorted lane entries of every vehicle of every world, for leader/follower queries.

    ``group`` and ``padded_vehicle`` hold the (world, lane) group and the vehicle of each sorted
    entry with a sentinel (-1) before the first and after the last entry, so that a query reads
    its neighbour's group at a search position without checking the array bounds."""

    keys: np.ndarray  # sorted float64 keys
    vehicle: np.ndarray  # vehicle index of each sorted entry
    primary_position: np.ndarray  # sorted position of each vehicle's lowest-lane entry
    n_lanes: int
    span_m: float
    group: np.ndarray  # group of entry i at group[i + 1]; -1 at both ends
    padded_vehicle: np.ndarray  # vehicle of entry i at padded_vehicle[i + 1]; -1 at both ends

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
        straddling = indices(hi != lo)
        index = np.concatenate([np.arange(len(s_m)), straddling])
        lanes = np.concatenate([lo, hi[straddling]])
        keys = _key(world[index], lanes, s_m[index], n_lanes, span_m)
        # Stable sort (timsort): near-linear when the vehicles are stored almost in key order,
        # which ``primary_order`` lets the caller keep from one step to the next.
        order = np.argsort(keys, kind="stable")
        position = np.empty(len(order), dtype=np.int64)
        position[order] = np.arange(len(order))
        keys = keys[order]
        group = _padded(np.floor(keys / span_m))
        padded_vehicle = _padded(index[order])
        return cls(
            keys, padded_vehicle[1:-1], position[: len(s_m)], n_lanes, span_m, group, padded_vehicle
        )

    def primary_order(self) -> np.ndarray:
        """Vehicle indices sorted by (world, lowest footprint lane, s)."""
        return self.vehicle[np.sort(self.primary_position)]

    def primary_leader(self) -> np.ndarray:
        """Leader of every vehicle in its lowest footprint lane (its lane when lane keeping),
        read off the sorted entries without a search; -1 when none."""
        return self._in_group(self.primary_position + 2, self.group[self.primary_position + 1])

    def leader(self, world: np.ndarray, lane: np.ndarray, s_m: np.ndarray) -> np.ndarray:
        """Index of the nearest vehicle strictly ahead of s in (world, lane), or -1."""
        group, keys = self._query_keys(world, lane, s_m)
        return self._in_group(np.searchsorted(self.keys, keys, side="right") + 1, group)

    def leader_and_follower(
        self, world: np.ndarray, lane: np.ndarray, s_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the nearest vehicles strictly ahead of and strictly behind s in
        (world, lane), or -1."""
        group, keys = self._query_keys(world, lane, s_m)
        ahead = np.searchsorted(self.keys, keys, side="right") + 1
        behind = np.searchsorted(self.keys, keys, side="left")
        return self._in_group(ahead, group), self._in_group(behind, group)

    def adjacent_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(follower, leader) vehicle indices of consecutive entries in the same (world, lane)."""
        group = self.group[1:-1]
        same = group[1:] == group[:-1]
        same &= self.vehicle[1:] != self.vehicle[:-1]
        return self.vehicle[:-1][same], self.vehicle[1:][same]

    def _query_keys(
        self, world: np.ndarray, lane: np.ndarray, s_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        group = world.astype(np.int64) * self.n_lanes + lane
        return group, group * self.span_m + (np.asarray(s_m, dtype=np.float64) + 1000.0)

    def _in_group(self, padded_position: np.ndarray, group: np.ndarray) -> np.ndarray:
        """The vehicle of the entry at each padded position if it is in ``group``, else -1."""
        return np.where(
            self.group[padded_position] == group, self.padded_vehicle[padded_position], -1
        )


def _padded(values: np.ndarray) -> np.ndarray:
    """``values`` as int64 between two sentinels -1."""
    out = np.empty(len(values) + 2, dtype=np.int64)
    out[0] = out[-1] = -1
    out[1:-1] = values
    return out


def _key(
    world: np.ndarray, lane: np.ndarray, s_m: np.ndarray, n_lanes: int, span_m: float
) -> np.ndarray:
    group = world.astype(np.int64) * n_lanes + lane
    return group * span_m + (np.asarray(s_m, dtype=np.float64) + 1000.0)


def gap_to(
    index: np.ndarray, s_m: np.ndarray, own_s_m: np.ndarray, length_m: float, ahead: bool
) -> np.ndarray:
    """Bumper-to-bumper gap [m] to the vehicles ``index`` (-1 → inf) from positions ``own_s_m``."""
    if len(s_m) == 0:
        return np.full(len(index), np.inf)
    other = s_m[index]
    gap = (other - own_s_m) if ahead else (own_s_m - other)
    return np.where(index >= 0, gap - length_m, np.inf)


def value_of(index: np.ndarray, values: np.ndarray, missing: float) -> np.ndarray:
    """``values[index]`` where a vehicle was found, ``missing`` where the index is -1."""
    if len(values) == 0:
        return np.full(len(index), missing, dtype=np.float64)
    return np.where(index >= 0, values[index], missing)
