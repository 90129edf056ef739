"""Shards and datasets: the simulator's runs logged step by step to MCAP.

A shard is a pure task, (resolved config, seed, shard index, behaviour policy) → one MCAP file:
nothing in it depends on process-global state, so local runs map shards onto worker processes and
a cluster engine (Ray) can run the same :func:`run_shard` when users outgrow one machine. The
random sources of a shard come from ``SeedSequence(seed, spawn_key=(shard_index,))``: a key for
the simulator's counter-based streams (``lcpipe.hashing``), a generator for the behaviour
policy's exploration noise.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import lcpipe
from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.data.dataset import add_shard, create_dataset
from lcpipe.data.episodes import OUTCOMES, classify_outcomes
from lcpipe.data.foxglove import SceneOptions
from lcpipe.data.writer import ShardWriter
from lcpipe.errors import DatasetError
from lcpipe.sim.controllers import Policy, make_policy
from lcpipe.sim.world import Simulator, StepRecord

#: (scenario, noise generator) → the behaviour policy of a shard. Must be picklable (a module-level
#: function or a functools.partial of one) so shards can run in worker processes.
PolicyFactory = Callable[[ScenarioConfig, np.random.Generator], Policy]

PROGRESS_EVERY_STEPS = 50


def baseline_policy(cfg: ScenarioConfig, rng: np.random.Generator) -> Policy:
    """The baseline controller ``cfg.behaviour.policy`` names (pd / quintic) with its noise."""
    return make_policy(
        cfg.behaviour, cfg.controller, cfg.lane_change.yaw_accel_max_radps2, rng, cfg.run.dt_s
    )


def shard_generators(seed: int, shard_index: int) -> tuple[int, np.random.Generator]:
    """Independent random sources of one shard: the simulator's 64-bit key and the behaviour
    policy's generator (exploration noise)."""
    sim_seq, policy_seq = np.random.SeedSequence(seed, spawn_key=(shard_index,)).spawn(2)
    return int(sim_seq.generate_state(1, dtype=np.uint64)[0]), np.random.default_rng(policy_seq)


@dataclass(frozen=True)
class ShardTask:
    """Everything one shard depends on."""

    cfg: ScenarioConfig
    seed: int
    shard_index: int
    path: Path
    policy_name: str
    policy_factory: PolicyFactory = baseline_policy
    lane_changes: int | None = None  # stop after this many finished lane changes (else duration)
    foxglove: bool = False


@dataclass
class ShardCounts:
    """What one shard holds (recorded in the dataset manifest and summed for the summary)."""

    steps: int = 0
    vehicle_steps: int = 0
    agent_rows: int = 0
    lane_changes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))
    returns: int = 0

    def add_record(self, record: StepRecord, last: bool = False) -> None:
        self.steps += 1
        self.vehicle_steps += len(record.traffic["s_m"])
        agents = record.agents
        self.agent_rows += len(agents["final"])
        if not agents["final"].any():  # most steps: no episode ended
            return
        ended = agents["final"] & (agents["kind"] == 0)
        if ended.any():
            flags = classify_outcomes(
                agents["collided"][ended],
                agents["aborted"][ended],
                agents["terminated"][ended],
                agents["truncated"][ended],
                cut_by_log_end=last,
            )
            for name, n in zip(*np.unique(flags["outcome"], return_counts=True), strict=True):
                self.lane_changes[str(name)] += int(n)
        self.returns += int(np.count_nonzero(agents["final"] & (agents["kind"] == 1)))

    @property
    def lane_changes_total(self) -> int:
        return sum(self.lane_changes.values())

    def as_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "vehicle_steps": self.vehicle_steps,
            "agent_rows": self.agent_rows,
            "lane_changes": dict(self.lane_changes),
            "lane_changes_total": self.lane_changes_total,
            "returns": self.returns,
        }


def shard_metadata(task: ShardTask) -> dict[str, str]:
    """The self-describing ``lcpipe.shard`` record of a shard (no wall-clock time)."""
    return {
        "lcpipe_version": lcpipe.__version__,
        "config_json": config.to_json(task.cfg),
        "config_hash": config.config_hash(task.cfg),
        "seed": str(task.seed),
        "shard_index": str(task.shard_index),
        "behaviour_policy": task.policy_name,
        "worlds": str(task.cfg.run.worlds),
        "dt_s": repr(task.cfg.run.dt_s),
    }


def run_shard(task: ShardTask, progress: Callable[[int, int, int], None] | None = None) -> dict:
    """Simulate one shard and log every step to ``task.path``; returns its counts.

    Warm-up steps (no lane-change commands) are simulated but not logged. The last logged step
    closes every running manoeuvre as truncated, so every logged episode has its final row.
    """
    cfg = task.cfg
    sim_seed, policy_rng = shard_generators(task.seed, task.shard_index)
    sim = Simulator(cfg, sim_seed, task.policy_factory(cfg, policy_rng))
    for _ in range(round(cfg.run.warmup_s / cfg.run.dt_s)):
        sim.step(commands=False)
    steps = max(round(cfg.run.duration_s / cfg.run.dt_s), 1)
    if task.lane_changes is not None:
        steps = 10**9
    counts = ShardCounts()
    scene = None
    if task.foxglove:  # vehicles drawn at their configured size, lane lines from the road
        scene = SceneOptions(
            vehicle_length_m=cfg.traffic.vehicle_length_m,
            vehicle_width_m=cfg.traffic.vehicle_width_m,
            lane_lines=sim.road.lane_lines_world(),
        )
    with ShardWriter(task.path, shard_metadata(task), foxglove=scene) as writer:
        for i in range(steps):
            quota_met = (
                task.lane_changes is not None and counts.lane_changes_total >= task.lane_changes
            )
            close = i == steps - 1 or quota_met
            record = sim.step(close=close)
            writer.write_step(
                record.step, record.time_s, record.traffic, record.agents, record.events
            )
            counts.add_record(record, last=close)
            if progress is not None and (i % PROGRESS_EVERY_STEPS == 0 or close):
                progress(task.shard_index, counts.steps, counts.lane_changes_total)
            if close:
                break
    return counts.as_dict()


@dataclass
class SimulationSummary:
    """What ``lcpipe simulate`` did, for the end-of-run table."""

    dataset: Path
    shards: int
    simulated_time_s: float
    vehicle_steps: int
    lane_changes: dict[str, int]
    bytes_written: int
    wall_s: float

    @property
    def vehicle_steps_per_s(self) -> float:
        return self.vehicle_steps / max(self.wall_s, 1e-9)


def _worker_init() -> None:
    """Workers turn SIGTERM into KeyboardInterrupt so their writers finish the file."""
    signal.signal(signal.SIGTERM, _raise_interrupt)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _run_shard_queued(task: ShardTask, queue: Any) -> dict:
    return run_shard(task, lambda *msg: queue.put(msg))


def simulate_dataset(
    cfg: ScenarioConfig,
    out: Path,
    *,
    seed: int = 0,
    shards: int = 1,
    workers: int | None = None,
    lane_changes: int | None = None,
    policy_name: str | None = None,
    policy_factory: PolicyFactory = baseline_policy,
    foxglove: bool = False,
    overwrite: bool = False,
    progress: Callable[[int, int, int], None] | None = None,
) -> SimulationSummary:
    """Run ``shards`` shards (in ``workers`` processes; default: the machine's cores) into the
    dataset folder ``out``, recording each finished shard in its manifest.

    An interrupted run (Ctrl-C, SIGTERM, an exception) keeps the finished shards in the manifest,
    leaves unfinished ones as valid ``*.incomplete.mcap`` files (never under a final name), and
    raises :class:`DatasetError` saying what was kept.
    """
    policy_name = policy_name or cfg.behaviour.policy
    workers = max(1, min(workers or os.cpu_count() or 1, shards))
    create_dataset(out, out.name, config.to_json(cfg), policy_name, overwrite=overwrite)
    per_shard = None if lane_changes is None else math.ceil(lane_changes / shards)
    tasks = [
        ShardTask(
            cfg,
            seed,
            k,
            out / "shards" / f"shard_{k:05d}.mcap",
            policy_name,
            policy_factory,
            per_shard,
            foxglove,
        )
        for k in range(shards)
    ]
    totals = ShardCounts()
    done: list[ShardTask] = []
    start = time.perf_counter()
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)

    def record(task: ShardTask, counts: dict) -> None:
        add_shard(out, task.path, task.seed, task.shard_index, counts)
        done.append(task)
        totals.steps += counts["steps"]
        totals.vehicle_steps += counts["vehicle_steps"]
        for name in OUTCOMES:
            totals.lane_changes[name] += counts["lane_changes"][name]

    try:
        if workers == 1:
            for task in tasks:
                record(task, run_shard(task, progress))
        else:
            _run_pool(tasks, workers, record, progress)
    except (KeyboardInterrupt, Exception) as exc:
        incomplete = sorted((out / "shards").glob("*.incomplete.mcap"))
        for tmp in (out / "shards").glob("*.tmp"):
            tmp.unlink()
        kept = ", ".join(t.path.name for t in done) or "none"
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise DatasetError(
            f"{out}: simulation interrupted ({type(exc).__name__}: {why}); kept {len(done)} "
            f"complete shard(s) in the manifest ({kept}); {len(incomplete)} unfinished shard(s) "
            f"left as *.incomplete.mcap (valid MCAP files, readable and recoverable)"
        ) from exc
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    wall_s = time.perf_counter() - start
    return SimulationSummary(
        dataset=out,
        shards=len(done),
        simulated_time_s=totals.steps * cfg.run.dt_s,
        vehicle_steps=totals.vehicle_steps,
        lane_changes=totals.lane_changes,
        bytes_written=sum(t.path.stat().st_size for t in done),
        wall_s=wall_s,
    )


def _run_pool(
    tasks: list[ShardTask],
    workers: int,
    record: Callable[[ShardTask, dict], None],
    progress: Callable[[int, int, int], None] | None,
) -> None:
    context = multiprocessing.get_context("spawn")
    with context.Manager() as manager:
        queue = manager.Queue()
        pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_init)
        try:
            pending: dict[Future, ShardTask] = {
                pool.submit(_run_shard_queued, t, queue): t for t in tasks
            }
            while pending:
                finished, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while not queue.empty():
                    msg = queue.get()
                    if progress is not None:
                        progress(*msg)
                for fut in finished:
                    record(pending.pop(fut), fut.result())
        except BaseException:
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()  # SIGTERM → KeyboardInterrupt → the writer finishes the file
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
