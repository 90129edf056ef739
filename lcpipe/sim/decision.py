"""Decision module: which vehicles are commanded to change lanes, and to which adjacent lane.

Only commanded vehicles change lanes. ``random`` commands each eligible vehicle with probability
1 − exp(−rate·dt) per step (a Poisson process; each draw is keyed by world, vehicle and step)
toward a random adjacent lane; ``pass_slower`` commands a vehicle whose leader, within the
look-ahead gap, is slower than its own desired speed by the margin, toward the left lane (the
right one from the leftmost lane). Eligible: lane keeping, cool-down over, not within the
road-end margin nor the first 50 m (the departure zone).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lcpipe.config import LaneChangeConfig
from lcpipe.data.schemas import EventKind
from lcpipe.hashing import uniform_from
from lcpipe.sim.arrays import indices
from lcpipe.sim.neighbours import LaneIndex, gap_to, value_of
from lcpipe.sim.road import Road
from lcpipe.sim.vehicles import LANE_KEEPING, WAITING_FOR_GAP, Vehicles

DEPARTURE_ZONE_M = 50.0
STREAM_COMMAND = 3  # lcpipe.hashing stream of the command draws (see world.py)


def issue_commands(
    veh: Vehicles,
    road: Road,
    index: LaneIndex,
    seed_state: np.ndarray,
    step: int,
    cfg: LaneChangeConfig,
    dt_s: float,
    events: Any,
    vehicle_length_m: float,
) -> None:
    """Put newly commanded vehicles into WAITING with their target lane (in place)."""
    if road.n_lanes < 2:
        return
    eligible = indices(
        (veh.status == LANE_KEEPING)
        & (veh.timer_s <= 0.0)
        & (veh.remove == 0)
        & (veh.s_m > DEPARTURE_ZONE_M)
        & (veh.s_m < road.length_m - cfg.road_end_margin_m)
    )
    if len(eligible) == 0:
        return
    lane = road.lane_of(veh.d_m[eligible])
    if cfg.decision == "random":
        p = 1.0 - np.exp(-cfg.command_rate_per_s * dt_s)
        vehicle_key = (veh.world[eligible] << 32) | veh.vehicle_id[eligible]
        u = uniform_from(seed_state, (STREAM_COMMAND << 40) | step, vehicle_key)
        chosen = u < p
        left = u < 0.5 * p  # given u < p, u/p is again uniform: one draw picks the side too
    else:
        s = veh.s_m[eligible]
        lead = index.leader(veh.world[eligible], lane, s)
        gap = gap_to(lead, veh.s_m, s, vehicle_length_m, ahead=True)
        lead_speed = value_of(lead, veh.speed_mps, np.inf)
        chosen = (gap < cfg.pass_lookahead_m) & (
            lead_speed < veh.desired_speed_mps[eligible] - cfg.pass_speed_margin_mps
        )
        left = np.ones(len(eligible), dtype=bool)
    target = np.where(left, lane + 1, lane - 1)
    target = np.where(target >= road.n_lanes, lane - 1, target)
    target = np.where(target < 0, lane + 1, target)
    which, target = eligible[chosen], target[chosen]
    veh.status[which] = WAITING_FOR_GAP
    veh.origin_lane[which] = lane[chosen]
    veh.target_lane[which] = target
    veh.timer_s[which] = cfg.command_wait_s
    veh.rejected_logged[which] = 0
    events.add(EventKind.COMMANDED, veh, which)
