"""The vectorized highway simulator: many independent worlds stepped together in one set of arrays.

One step (dt) of every world, in order:

A. remove vehicles that collided in the last step or passed the road end (a manoeuvre still
   running at the road end is truncated);
B. sort all lane entries by (world, lane, s) → leaders and followers (``neighbours.LaneIndex``);
C. detect collisions: consecutive entries of a lane whose footprints overlap;
D. end manoeuvres: collided, completed (on the target centre with small lateral error, heading and
   yaw rate), truncated (time limit) or aborted (the gap re-check failed; the vehicle then steers
   back to its original lane centre in a new ``RETURN`` episode);
E. decision module: new lane-change commands; waiting vehicles whose gap is acceptable start a
   manoeuvre, the others wait until their command expires;
F. longitudinal acceleration: IDM/IDM+ toward the leader, and for a lane-changing vehicle the
   minimum of that toward the current-lane and the target-lane leader (paper §3.2);
G. lateral action: the policy's yaw acceleration for every agent;
H. integrate (yaw accel → yaw rate → heading → lateral offset, with the road curvature) and
   compute the three reward components from the post-step state;
I. departures: per lane every U(lo, hi) s, when the entry is free.

Each step returns a :class:`StepRecord`: every vehicle's state at the start of the step (traffic),
one row per agent per step (state, action, rewards) plus a ``final`` row holding the state an
episode ended in with its outcome flags, and the events of the step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lcpipe.config import ScenarioConfig
from lcpipe.data.schemas import EVENTS, AgentKind, EventKind
from lcpipe.hashing import seed_state, uniform_from
from lcpipe.sim.arrays import clamp, indices
from lcpipe.sim.controllers import Policy
from lcpipe.sim.decision import issue_commands
from lcpipe.sim.gap import gap_acceptable, gap_params
from lcpipe.sim.idm import idm_acceleration, idm_params
from lcpipe.sim.kinematics import ballistic_step, lateral_step
from lcpipe.sim.neighbours import LaneIndex, gap_to, value_of
from lcpipe.sim.road import Road
from lcpipe.sim.vehicles import (
    CHANGING_LANES,
    LANE_KEEPING,
    RETURNING,
    WAITING_FOR_GAP,
    Vehicles,
)

#: Random streams (``lcpipe.hashing``): every draw is keyed by (seed, stream, world, ...), so a
#: world's traffic depends on nothing outside it.
STREAM_FIRST_DEPARTURE, STREAM_DEPARTURE, STREAM_COMMAND = 1, 2, 3

OUTCOME_FLAGS = ("terminated", "truncated", "aborted", "collided")


@dataclass
class StepRecord:
    """Everything logged for one step: column arrays per topic."""

    step: int
    time_s: float
    traffic: dict[str, np.ndarray]
    agents: dict[str, np.ndarray]
    events: dict[str, np.ndarray]


@dataclass
class _EventBuffer:
    blocks: list[dict[str, np.ndarray]] = field(default_factory=list)

    def add(self, kind: EventKind, veh: Vehicles, index: np.ndarray, **extra: np.ndarray) -> None:
        """Queue one event of ``kind`` for each vehicle index in ``index``."""
        n = len(index)
        if n == 0:
            return
        lane = veh.target_lane[index]
        block = {
            "world": veh.world[index],
            "vehicle_id": veh.vehicle_id[index],
            "kind": np.full(n, int(kind), dtype=np.int64),
            "episode_id": veh.episode_id[index],
            "other_vehicle_id": np.zeros(n, dtype=np.int64),
            "lane_from": veh.origin_lane[index],
            "lane_to": lane,
        }
        block.update(extra)
        self.blocks.append(block)

    def take(self) -> dict[str, np.ndarray]:
        blocks, self.blocks = self.blocks, []
        if len(blocks) == 1:
            return {k: blocks[0][k] for k in EVENTS.column_names}
        return {
            k: np.concatenate([b[k] for b in blocks]) if blocks else np.zeros(0, dtype=np.int64)
            for k in EVENTS.column_names
        }


class Simulator:
    """Paper scenario (or any configured one) for ``cfg.run.worlds`` independent worlds."""

    def __init__(self, cfg: ScenarioConfig, seed: int, policy: Policy) -> None:
        self.cfg = cfg
        self.seed = int(seed) % 2**64
        self.policy = policy
        self.road = Road(cfg.road)
        self.dt_s = cfg.run.dt_s
        self.n_worlds = cfg.run.worlds
        self.step_count = 0
        self.veh = Vehicles.empty()
        self._idm = idm_params(cfg.idm)
        self._gap = gap_params(cfg.lane_change)
        first_departure_max_s = cfg.traffic.departure_interval_s[1]
        worlds, lanes = np.ogrid[: self.n_worlds, : cfg.road.n_lanes]
        self._seed_state = seed_state(self.seed)
        self.next_departure_s = first_departure_max_s * uniform_from(
            self._seed_state, STREAM_FIRST_DEPARTURE, (worlds << 8) | lanes
        )
        self.departures = np.zeros((self.n_worlds, cfg.road.n_lanes), dtype=np.int64)
        self.next_vehicle_id = np.ones(self.n_worlds, dtype=np.int64)
        self.next_episode_id = 1
        self._events = _EventBuffer()
        self._index: LaneIndex | None = None
        self._arrivals: Vehicles | None = None  # departures, joined at the next step's start
        self._pending_final: list[tuple[np.ndarray | None, dict[str, np.ndarray]]] = []

    @property
    def time_s(self) -> float:
        return self.step_count * self.dt_s

    # -- one step ---------------------------------------------------------------------------

    def step(self, *, commands: bool = True, close: bool = False) -> StepRecord:
        """Advance every world by dt. ``commands=False`` issues no lane-change commands (warm-up);
        ``close=True`` ends every running manoeuvre as truncated (the last step of a shard)."""
        lc = self.cfg.lane_change
        road = self.road
        self._remove_departed()
        v = self.veh
        self._index = index = LaneIndex.build(
            v.world,
            v.s_m,
            v.d_m,
            n_lanes=road.n_lanes,
            lane_width_m=road.lane_width_m,
            vehicle_width_m=self.cfg.traffic.vehicle_width_m,
            road_length_m=road.length_m,
        )
        collided = self._detect_collisions(index)
        self._end_manoeuvres(index, collided, close)
        if commands and not close:
            issue_commands(
                v,
                road,
                index,
                self._seed_state,
                self.step_count,
                lc,
                self.dt_s,
                self._events,
                self.cfg.traffic.vehicle_length_m,
            )
        self._check_waiting(index)

        accel = self._longitudinal_accel(index)
        traffic = self._traffic_fields(accel)
        agents = indices(v.is_agent & (v.remove == 0))
        pose = tuple(traffic[k][agents] for k in ("x_m", "y_m", "yaw_rad"))
        fields = self._agent_fields(agents, accel, pose)
        yaw_accel = np.zeros(len(agents))
        if len(agents):
            yaw_accel = clamp(
                np.asarray(self.policy.act(fields), dtype=np.float64),
                -lc.yaw_accel_max_radps2,
                lc.yaw_accel_max_radps2,
            )
        final_rows = self._take_final_rows(accel)

        self._integrate(accel, agents, yaw_accel)
        rewards = self._rewards(agents, yaw_accel)
        rows = _action_rows(fields, yaw_accel, rewards)
        record = StepRecord(
            step=self.step_count,
            time_s=self.time_s,
            traffic=traffic,
            agents=_concat_rows([*final_rows, rows]),
            events=self._events.take(),
        )
        self._depart(index)
        self.step_count += 1
        return record

    # -- A. removal ---------------------------------------------------------------------------

    def _remove_departed(self) -> None:
        """Drop departed and collided vehicles, join last step's departures, and store the
        vehicles in last step's sorted order so that this step's sort sees nearly sorted keys."""
        if self._arrivals is not None:
            self.veh, self._arrivals = self.veh.extend(self._arrivals), None
        v = self.veh
        left = v.s_m >= self.road.length_m
        running = indices(left & v.is_agent & (v.remove == 0))
        if len(running):
            # Removed before this step's acceleration exists: the final row keeps the last one.
            rows = self._finish(running, "truncated")
            rows["accel_mps2"] = v.accel_mps2[running]
            self._pending_final.append((None, rows))
        self._events.add(EventKind.LEFT, v, indices(left))
        if self._index is None:
            order = np.arange(len(v))
        else:  # vehicles added since the last sort go last
            order = self._index.primary_order()
            if len(order) < len(v):
                order = np.concatenate([order, np.arange(len(order), len(v))])
        keep = ~(left | (v.remove != 0))
        self.veh = v.take(order if keep.all() else order[keep[order]])

    # -- C. collisions ------------------------------------------------------------------------

    def _detect_collisions(self, index: LaneIndex) -> np.ndarray:
        """Footprint overlap of consecutive vehicles in a lane (Frenet rectangles), and road
        departures: a vehicle whose centre is beyond a road edge has crashed (into the barrier;
        its COLLISION event has other_vehicle_id 0)."""
        v = self.veh
        tr = self.cfg.traffic
        follower, leader = index.adjacent_pairs()
        overlap = (np.abs(v.s_m[leader] - v.s_m[follower]) < tr.vehicle_length_m) & (
            np.abs(v.d_m[leader] - v.d_m[follower]) < tr.vehicle_width_m
        )
        follower, leader = follower[overlap], leader[overlap]
        if len(follower):
            pair = np.unique(np.stack([follower, leader], axis=1), axis=0)
            follower, leader = pair[:, 0], pair[:, 1]
        collided = np.zeros(len(v), dtype=bool)
        collided[follower] = True
        collided[leader] = True
        for me, other in ((follower, leader), (leader, follower)):
            self._events.add(EventKind.COLLISION, v, me, other_vehicle_id=v.vehicle_id[other])
        road_width_m = self.road.n_lanes * self.road.lane_width_m
        off_road = indices(((v.d_m < 0.0) | (v.d_m > road_width_m)) & ~collided)
        self._events.add(EventKind.COLLISION, v, off_road)
        collided[off_road] = True
        v.remove[collided] = 1
        return collided

    # -- D. end of manoeuvres ----------------------------------------------------------------

    def _end_manoeuvres(self, index: LaneIndex, collided: np.ndarray, close: bool) -> None:
        v = self.veh
        lc = self.cfg.lane_change
        agents = indices(v.is_agent)
        if len(agents) == 0:
            return
        s, speed = v.s_m[agents], v.speed_mps[agents]
        deviation = self.road.lane_center_m(v.target_lane[agents]) - v.d_m[agents]
        road_rate = self.road.curvature_1pm(s) * speed
        elapsed_s = (self.step_count - v.episode_start_step[agents]) * self.dt_s
        done = (
            (np.abs(deviation) < lc.done_lateral_error_m)
            & (np.abs(v.heading_rad[agents]) < lc.done_heading_rad)
            & (np.abs(v.yaw_rate_radps[agents] - road_rate) < lc.done_yaw_rate_radps)
        )
        crashed = collided[agents]
        completed = ~crashed & done
        running = ~crashed & ~completed
        aborted = np.zeros(len(agents), dtype=bool)
        if close:
            timed_out = running
        else:
            changing = indices(running & (v.status[agents] == CHANGING_LANES))
            aborted[changing[~self._gap_ok(index, agents[changing])]] = True
            timed_out = running & ~aborted & (elapsed_s >= lc.max_duration_s - 1e-9)
        for mask, outcome in (
            (crashed, "collided"),
            (completed, "terminated"),
            (aborted, "aborted"),
            (timed_out, "truncated"),
        ):
            if mask.any():
                which = agents[mask]
                self._pending_final.append((which, self._finish(which, outcome)))
        if aborted.any():
            which = agents[aborted]
            self._start_episodes(which, v.origin_lane[which], AgentKind.RETURN_AFTER_ABORT)

    def _finish(self, which: np.ndarray, outcome: str) -> dict[str, np.ndarray]:
        """End the episodes of vehicles ``which``: log the event, put the vehicle back to lane
        keeping and return its final rows (the state the episode ended in, with outcome flags).

        A completed vehicle is placed exactly on the target centre (it is within the completion
        tolerances); a truncated one on the nearest lane centre; an aborted one keeps its state
        and starts a RETURN episode; a collided one is removed at the next step."""
        v = self.veh
        rows = self._agent_fields(which, accel=None)
        rows["final"] = np.ones(len(which), dtype=bool)
        for flag in OUTCOME_FLAGS:
            rows[flag] = np.full(len(which), flag == outcome)
        # A crash interrupts the manoeuvre like a time limit does: with no crash penalty in the
        # paper's reward, ending the costs there would make crashing look good to a learner,
        # so the transition is truncated (bootstrapped), not terminated.
        rows["truncated"] |= outcome == "collided"
        kind = {
            "collided": None,
            "terminated": EventKind.COMPLETED,
            "aborted": EventKind.ABORTED,
            "truncated": EventKind.TRUNCATED,
        }[outcome]
        if kind is not None:
            self._events.add(kind, v, which)
        if outcome == "aborted":
            return rows
        if outcome == "collided":
            v.status[which] = LANE_KEEPING
            v.episode_id[which] = 0
            return rows
        lane = v.target_lane[which] if outcome == "terminated" else self.road.lane_of(v.d_m[which])
        v.d_m[which] = self.road.lane_center_m(lane)
        v.heading_rad[which] = 0.0
        v.status[which] = LANE_KEEPING
        v.target_lane[which] = lane
        v.origin_lane[which] = lane
        v.episode_id[which] = 0
        v.timer_s[which] = self.cfg.lane_change.cooldown_s
        return rows

    def _start_episodes(self, which: np.ndarray, target_lane: np.ndarray, kind: AgentKind) -> None:
        v = self.veh
        n = len(which)
        if n == 0:
            return
        origin = (
            self.road.lane_of(v.d_m[which])
            if kind == AgentKind.LANE_CHANGE
            else v.target_lane[which]
        )
        v.status[which] = CHANGING_LANES if kind == AgentKind.LANE_CHANGE else RETURNING
        v.origin_lane[which] = origin
        v.target_lane[which] = target_lane
        v.episode_id[which] = np.arange(self.next_episode_id, self.next_episode_id + n)
        self.next_episode_id += n
        v.episode_start_step[which] = self.step_count
        v.episode_kind[which] = int(kind)
        v.initial_deviation_m[which] = self.road.lane_center_m(target_lane) - v.d_m[which]

    # -- E. gap acceptance ------------------------------------------------------------------

    def _gap_ok(self, index: LaneIndex, which: np.ndarray) -> np.ndarray:
        """Gap acceptance (``gap.gap_acceptable``) toward each vehicle's target lane."""
        v = self.veh
        if len(which) == 0:
            return np.zeros(0, dtype=bool)
        world, lane, s = v.world[which], v.target_lane[which], v.s_m[which]
        lead, follow = index.leader_and_follower(world, lane, s)
        length = self.cfg.traffic.vehicle_length_m
        return gap_acceptable(
            v.speed_mps[which],
            gap_to(lead, v.s_m, s, length, ahead=True),
            value_of(lead, v.speed_mps, 0.0),
            gap_to(follow, v.s_m, s, length, ahead=False),
            value_of(follow, v.speed_mps, 0.0),
            **self._gap,
        )

    def _check_waiting(self, index: LaneIndex) -> None:
        v = self.veh
        waiting = indices((v.status == WAITING_FOR_GAP) & (v.remove == 0))
        if len(waiting) == 0:
            return
        room = v.s_m[waiting] < self.road.length_m - self.cfg.lane_change.road_end_margin_m
        ok = self._gap_ok(index, waiting) & room
        accepted, rejected = waiting[ok], waiting[~ok]
        self._events.add(EventKind.GAP_ACCEPTED, v, accepted)
        self._start_episodes(accepted, v.target_lane[accepted], AgentKind.LANE_CHANGE)
        first = rejected[v.rejected_logged[rejected] == 0]
        self._events.add(EventKind.GAP_REJECTED, v, first)
        v.rejected_logged[first] = 1
        v.timer_s[rejected] -= self.dt_s
        expired = rejected[v.timer_s[rejected] <= 0.0]
        self._events.add(EventKind.COMMAND_EXPIRED, v, expired)
        v.status[expired] = LANE_KEEPING
        v.target_lane[expired] = v.origin_lane[expired]
        v.timer_s[expired] = self.cfg.lane_change.cooldown_s

    # -- F. longitudinal ----------------------------------------------------------------------

    def _longitudinal_accel(self, index: LaneIndex) -> np.ndarray:
        """IDM/IDM+ toward the leader; lane changers take the min over both lanes' leaders.

        One IDM evaluation covers every vehicle toward its leader, then each lane changer toward
        the leaders in its origin and in its target lane."""
        v = self.veh
        n = len(v)
        lead = index.primary_leader()
        follower = np.arange(n)
        changers = indices(v.is_agent)
        m = len(changers)
        if m:
            lanes = np.concatenate([v.origin_lane[changers], v.target_lane[changers]])
            both = np.concatenate([changers, changers])
            lead = np.concatenate([lead, index.leader(v.world[both], lanes, v.s_m[both])])
            follower = np.concatenate([follower, both])
        s = v.s_m[follower]
        accel = idm_acceleration(
            v.speed_mps[follower],
            gap_to(lead, v.s_m, s, self.cfg.traffic.vehicle_length_m, ahead=True),
            value_of(lead, v.speed_mps, 0.0),
            v.desired_speed_mps[follower],
            **self._idm,
        )
        if m:
            accel[changers] = np.minimum(accel[n : n + m], accel[n + m :])
        return accel[:n]

    # -- records ------------------------------------------------------------------------------

    def _agent_fields(
        self,
        which: np.ndarray,
        accel: np.ndarray | None,
        pose: tuple[np.ndarray, ...] | None = None,
    ) -> dict[str, np.ndarray]:
        """Raw agent fields (``lcpipe.observation.AGENT_STATE_FIELDS``) of vehicles ``which``;
        ``pose`` is their world (x, y, yaw) when already computed (the traffic rows')."""
        a = self.veh.take(which)  # a copy: the fields are views of its two arrays
        n = len(which)
        x, y, yaw = pose if pose is not None else self.road.to_world(a.s_m, a.d_m, a.heading_rad)
        steps = self.step_count - a.episode_start_step
        lane_width_m = np.empty(n)
        lane_width_m.fill(self.road.lane_width_m)
        return {
            "world": a.world,
            "vehicle_id": a.vehicle_id,
            "episode_id": a.episode_id,
            "step_index": steps,
            "kind": a.episode_kind,
            "final": np.zeros(n, dtype=bool),
            "speed_mps": a.speed_mps,
            "accel_mps2": accel[which] if accel is not None else np.zeros(n),
            "x_m": x,
            "y_m": y,
            "s_m": a.s_m,
            "d_m": a.d_m,
            "heading_rad": a.heading_rad,
            "yaw_rad": yaw,
            "yaw_rate_radps": a.yaw_rate_radps,
            "target_lane": a.target_lane,
            "origin_lane": a.origin_lane,
            "lane_width_m": lane_width_m,
            "curvature_1pm": self.road.curvature_1pm(a.s_m),
            "lateral_deviation_m": self.road.lane_center_m(a.target_lane) - a.d_m,
            "initial_lateral_deviation_m": a.initial_deviation_m,
            "elapsed_s": steps * self.dt_s,
        }

    def _take_final_rows(self, accel: np.ndarray) -> list[dict[str, np.ndarray]]:
        """Final rows queued this step, with the acceleration of this step's state filled in."""
        out = []
        for which, rows in self._pending_final:
            if which is not None:
                rows["accel_mps2"] = accel[which]
            for k in ("action_yaw_accel_radps2", "r_acce", "r_rate", "r_time"):
                rows[k] = np.zeros(len(rows["final"]))
            out.append(rows)
        self._pending_final = []
        return out

    def _traffic_fields(self, accel: np.ndarray) -> dict[str, np.ndarray]:
        # A copy (views of its two arrays): the record must not alias state arrays that the
        # integration updates in place.
        v = Vehicles(self.veh.floats.copy(), self.veh.ints.copy())
        x, y, yaw = self.road.to_world(v.s_m, v.d_m, v.heading_rad)
        return {
            "world": v.world,
            "vehicle_id": v.vehicle_id,
            "lane": self.road.lane_of(v.d_m),
            "target_lane": v.target_lane,
            "lc_status": v.status,
            "s_m": v.s_m,
            "d_m": v.d_m,
            "x_m": x,
            "y_m": y,
            "yaw_rad": yaw,
            "heading_rad": v.heading_rad,
            "speed_mps": v.speed_mps,
            "accel_mps2": accel,
            "yaw_rate_radps": v.yaw_rate_radps,
            "desired_speed_mps": v.desired_speed_mps,
        }

    # -- H. integration and rewards ------------------------------------------------------------

    def _integrate(self, accel: np.ndarray, agents: np.ndarray, yaw_accel: np.ndarray) -> None:
        """Advance every vehicle by ``kinematics``: agents laterally by their yaw acceleration,
        lane keepers along their lane centre (heading 0, yaw rate following the road)."""
        v = self.veh
        dt = self.dt_s
        speed_new, distance = ballistic_step(v.speed_mps, accel, dt)
        kappa = self.road.curvature_1pm(v.s_m)
        yaw_rate, heading, d, ds_agents = lateral_step(
            distance[agents],
            v.d_m[agents],
            v.heading_rad[agents],
            v.yaw_rate_radps[agents],
            yaw_accel,
            kappa[agents],
            dt,
        )
        ds = distance / (1.0 - kappa * v.d_m)
        v.yaw_rate_radps[:] = kappa * ds / dt
        ds[agents] = ds_agents
        v.yaw_rate_radps[agents] = yaw_rate
        v.heading_rad[agents] = heading
        v.d_m[agents] = d
        v.s_m += ds
        v.speed_mps[:] = speed_new
        v.accel_mps2[:] = accel
        v.timer_s[v.status == LANE_KEEPING] -= dt

    def _rewards(self, agents: np.ndarray, yaw_accel: np.ndarray) -> dict[str, np.ndarray]:
        """Paper eqs. (3)–(5) on the post-step state: r_acce = −w·|a_yaw|, r_rate = −w·|ω|,
        r_time = −w·|Δd_lat| (lateral deviation to the target-lane centre)."""
        w = self.cfg.reward
        v = self.veh
        deviation = self.road.lane_center_m(v.target_lane[agents]) - v.d_m[agents]
        return {
            "r_acce": -w.w_acce * np.abs(yaw_accel),
            "r_rate": -w.w_rate * np.abs(v.yaw_rate_radps[agents]),
            "r_time": -w.w_time * np.abs(deviation),
        }

    # -- I. departures -----------------------------------------------------------------------

    def _depart(self, index: LaneIndex) -> None:
        """Insert vehicles at s = 0 on lanes whose departure time has come and whose entry is
        free; the speed is capped at v0 and at a speed that is safe toward the first vehicle."""
        tr = self.cfg.traffic
        t_next = self.time_s + self.dt_s
        due_world, due_lane = np.nonzero(self.next_departure_s <= t_next + 1e-9)
        if len(due_world) == 0:
            return
        v = self.veh
        first = index.leader(due_world, due_lane, np.full(len(due_world), -999.0))
        gap = gap_to(first, v.s_m, np.zeros(len(first)), tr.vehicle_length_m, ahead=True)
        lead_speed = value_of(first, v.speed_mps, np.inf)
        idm = self.cfg.idm
        room = np.maximum(gap - idm.min_gap_m, 0.0)
        safe_speed = np.minimum(
            room / max(idm.time_headway_s, 0.1),
            lead_speed + np.sqrt(2.0 * idm.decel_comfort_mps2 * room),
        )
        go = safe_speed >= 1.0
        due_world, due_lane, safe_speed = due_world[go], due_lane[go], safe_speed[go]
        n = len(due_world)
        if n == 0:
            return
        count = self.departures[due_world, due_lane]
        self.departures[due_world, due_lane] += 1
        # substreams 0, 1, 2: desired speed, initial speed, time to the next departure
        substream = (STREAM_DEPARTURE << 8) | np.arange(3)[:, np.newaxis]
        u = uniform_from(self._seed_state, substream, (due_world << 40) | (due_lane << 32) | count)

        def draw(substream: int, bounds: tuple[float, float]) -> np.ndarray:
            return bounds[0] + (bounds[1] - bounds[0]) * u[substream]

        v0 = draw(0, tr.desired_speed_kmh) / 3.6
        speed0 = np.minimum(np.minimum(draw(1, tr.initial_speed_kmh) / 3.6, v0), safe_speed)
        self.next_departure_s[due_world, due_lane] = t_next + draw(2, tr.departure_interval_s)
        self._arrivals = self._new_vehicles(due_world, due_lane, np.zeros(n), speed0, v0)

    # -- placing vehicles by hand (tests, notebooks) ------------------------------------------

    def add_vehicles(
        self,
        world: np.ndarray,
        lane: np.ndarray,
        s_m: np.ndarray,
        speed_mps: np.ndarray,
        desired_speed_mps: np.ndarray,
    ) -> np.ndarray:
        """Insert lane-keeping vehicles on lane centres now; returns their vehicle ids.

        ``world`` must be sorted (ids are numbered per world in order)."""
        new = self._new_vehicles(world, lane, s_m, speed_mps, desired_speed_mps)
        self.veh = self.veh.extend(new)
        return new.vehicle_id.copy()

    def _new_vehicles(
        self,
        world: np.ndarray,
        lane: np.ndarray,
        s_m: np.ndarray,
        speed_mps: np.ndarray,
        desired_speed_mps: np.ndarray,
    ) -> Vehicles:
        """New lane-keeping vehicles with fresh ids (their ENTERED events logged)."""
        world = np.asarray(world, dtype=np.int64)
        lane = np.asarray(lane, dtype=np.int64)
        n = len(world)
        rank = np.arange(n) - np.searchsorted(world, world)
        ids = self.next_vehicle_id[world] + rank
        self.next_vehicle_id += np.bincount(world, minlength=self.n_worlds)
        new = Vehicles.new(
            n,
            world=world,
            vehicle_id=ids,
            s_m=s_m,
            d_m=self.road.lane_center_m(lane),
            speed_mps=speed_mps,
            desired_speed_mps=desired_speed_mps,
            origin_lane=lane,
            target_lane=lane,
        )
        self._events.add(EventKind.ENTERED, new, np.arange(n))
        return new

    def command(self, world: int, vehicle_id: int, target_lane: int) -> None:
        """Command one vehicle to change to ``target_lane`` (as the decision module would)."""
        v = self.veh
        (which,) = indices((v.world == world) & (v.vehicle_id == vehicle_id))
        v.status[which] = WAITING_FOR_GAP
        v.origin_lane[which] = v.target_lane[which]
        v.target_lane[which] = target_lane
        v.timer_s[which] = self.cfg.lane_change.command_wait_s
        v.rejected_logged[which] = 0
        self._events.add(EventKind.COMMANDED, v, np.array([which]))


def _action_rows(
    fields: dict[str, np.ndarray], yaw_accel: np.ndarray, rewards: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    n = len(yaw_accel)
    rows = dict(fields)
    rows["action_yaw_accel_radps2"] = yaw_accel
    rows.update(rewards)
    for flag in OUTCOME_FLAGS:
        rows[flag] = np.zeros(n, dtype=bool)
    return rows


def _concat_rows(blocks: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if len(blocks) == 1:  # most steps: no episode ended
        return blocks[0]
    keys = blocks[-1].keys()
    return {k: np.concatenate([b[k] for b in blocks]) for k in keys}
