"""Simulator in the loop: the online :class:`~lcpipe.rl.source.TransitionSource`.

Each training step advances the simulator by one step of dt; every lane-changing vehicle of every
world acts with the trainer's exploration policy (greedy B(s) plus decaying noise), and the step is
logged to MCAP exactly as ``lcpipe simulate`` logs it — an online run leaves a dataset behind in
``runs/<name>/dataset/``. The transitions are rebuilt from the step's agent rows by the same pairing
the offline loader uses (:func:`lcpipe.data.transitions.pair_rows`), so online and offline
training see identical tuples for identical logs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

import numpy as np

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.data.dataset import add_shard, create_dataset, load_manifest
from lcpipe.data.transitions import pair_rows, pairing_columns
from lcpipe.data.writer import ShardWriter
from lcpipe.observation import build_observation, spec_fields
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.replay import ReplayBuffer
from lcpipe.rl.source import EpisodeRecord, Policy
from lcpipe.sim.runner import ShardCounts, ShardTask, shard_generators, shard_metadata
from lcpipe.sim.world import Simulator, StepRecord

DATASET_DIR = "dataset"


class _ObservationPolicy:
    """Adapts an observation policy (the trainer's) to the simulator's field interface."""

    name = "online-qlearning"

    def __init__(self, spec: str, a_max_radps2: float, rng: np.random.Generator) -> None:
        self.spec = spec
        self.a_max_radps2 = a_max_radps2
        self.rng = rng
        self.current: Policy | None = None  # None: uniform random actions (warm-up)

    def act(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        n = len(fields["speed_mps"])
        if self.current is None:
            return self.rng.uniform(-self.a_max_radps2, self.a_max_radps2, size=n)
        return self.current.act(build_observation(fields, self.spec))


def _outcome(rows: Mapping[str, np.ndarray], i: int) -> str:
    if rows["collided"][i]:
        return "collided"
    if rows["terminated"][i]:
        return "completed"
    return "aborted" if rows["aborted"][i] else "truncated"


class OnlineSource:
    """Transitions from a live simulation; use as a context manager so the log is finished."""

    def __init__(self, scenario: ScenarioConfig, cfg: TrainConfig, run_dir: Path) -> None:
        # The log's reward components are the training weights, so logged and learned agree.
        self.scenario = dataclasses.replace(scenario, reward=cfg.reward)
        self.cfg = cfg
        self.obs_dim = len(spec_fields(cfg.observation))
        self.dataset = Path(run_dir) / DATASET_DIR
        shard_index = 0
        if (self.dataset / "manifest.json").is_file():  # a resumed run adds a shard
            shard_index = len(load_manifest(self.dataset).shards)
        else:
            create_dataset(
                self.dataset, self.dataset.name, config.to_json(self.scenario), "online-qlearning"
            )
        self.task = ShardTask(
            self.scenario,
            cfg.seed,
            shard_index,
            self.dataset / "shards" / f"shard_{shard_index:05d}.mcap",
            "online-qlearning",
        )
        sim_seed, policy_rng = shard_generators(cfg.seed, shard_index)
        self.policy = _ObservationPolicy(
            cfg.observation, self.scenario.lane_change.yaw_accel_max_radps2, policy_rng
        )
        self.sim = Simulator(self.scenario, sim_seed, self.policy)
        self.writer = ShardWriter(self.task.path, shard_metadata(self.task))
        self.counts = ShardCounts()
        self.dataset_ids: tuple[str, ...] = ()
        self._waiting: dict[str, np.ndarray] | None = None
        self._returns: dict[int, list[float]] = {}  # episode id: r_acce, r_rate, r_time, steps

    def __enter__(self) -> OnlineSource:
        self.writer.__enter__()
        for _ in range(round(self.scenario.run.warmup_s / self.scenario.run.dt_s)):
            self.sim.step(commands=False)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self._advance(close=True)
        self.writer.__exit__(exc_type, exc, tb)
        if exc_type is None:
            add_shard(
                self.dataset,
                self.task.path,
                self.cfg.seed,
                self.task.shard_index,
                self.counts.as_dict(),
            )

    # -- TransitionSource ------------------------------------------------------------------------

    def fill(self, buffer: ReplayBuffer, n_steps: int) -> None:
        """Warm-up: uniform random yaw accelerations until ``n_steps`` transitions are stored."""
        self.policy.current = None
        while len(buffer) < n_steps:
            self._advance(buffer)

    def step(self, buffer: ReplayBuffer, policy: Policy) -> Sequence[EpisodeRecord]:
        self.policy.current = policy
        return self._advance(buffer)

    def on_update(self, step: int) -> None:
        """Nothing scheduled per update."""

    # -- internals -------------------------------------------------------------------------------

    def _advance(self, buffer: ReplayBuffer | None = None, close: bool = False) -> list:
        """One logged simulator step: transitions into ``buffer``, finished lane changes out."""
        record = self.sim.step(close=close)
        self._log(record, last=close)
        transitions = self._pair(record.agents)
        if buffer is not None and len(transitions["action"]):
            buffer.extend(transitions)
        return self._finished_episodes(record.agents)

    def _log(self, record: StepRecord, last: bool) -> None:
        """Write the step to the shard and count it for the manifest."""
        self.writer.write_step(
            record.step, record.time_s, record.traffic, record.agents, record.events
        )
        self.counts.add_record(record, last=last)

    def _pair(self, rows: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Transitions completed by this step's agent rows; the pairing columns of action rows
        still waiting for their successor are kept for the next step."""
        columns = pairing_columns(rows, self.cfg.observation)
        if self._waiting is not None:
            columns = {k: np.concatenate([self._waiting[k], v]) for k, v in columns.items()}
        transitions, waiting = pair_rows(columns, self.cfg.reward)
        self._waiting = {k: v[waiting] for k, v in columns.items()}
        return transitions

    def _finished_episodes(self, rows: Mapping[str, np.ndarray]) -> list[EpisodeRecord]:
        """Per-episode sums of the reward components (paper eq. 6) of lane changes that ended.

        A loop over Python lists: at the few agent rows of a step (~20 in 8 worlds) it costs a
        fifth of a numpy version's fixed overhead per step. Returns after an abort (kind 1) are
        trained on, not reported, so they are not summed."""
        ended = []
        columns = ("episode_id", "final", "kind", "r_acce", "r_rate", "r_time")
        episode, final, kind, r_acce, r_rate, r_time = (rows[k].tolist() for k in columns)
        for i, ep in enumerate(episode):
            if kind[i] != 0:
                continue
            sums = self._returns.setdefault(ep, [0.0, 0.0, 0.0, 0])
            if not final[i]:
                sums[0] += r_acce[i]
                sums[1] += r_rate[i]
                sums[2] += r_time[i]
                sums[3] += 1
                continue
            acce, rate, time_, n = self._returns.pop(ep)
            ended.append(
                EpisodeRecord(
                    total_reward=acce + rate + time_,
                    reward_acce=acce,
                    reward_rate=rate,
                    reward_time=time_,
                    outcome=_outcome(rows, i),
                    length_steps=n,
                )
            )
        return ended
