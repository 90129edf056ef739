"""The simulator in a second process: the same data as in one process, one step later; errors
on either side end both cleanly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.data.dataset import load_manifest
from lcpipe.rl.actor import ActorError, ActorProcessSource
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.online import OnlineSource
from lcpipe.rl.replay import ReplayBuffer

TINY = ["run.worlds=3", "run.warmup_s=20", "lane_change.command_rate_per_s=0.2"]
STEPS = 120


class Steer:
    """A fixed (not learning) observation policy: yaw acceleration against the lateral deviation,
    yaw rate and heading (extended spec), so lane changes start, run and end."""

    def __init__(self) -> None:
        self.calls = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        heading, yaw_rate, deviation = obs[:, 4], obs[:, 8], obs[:, 9]
        return np.clip(0.08 * deviation - 1.2 * heading - 1.5 * yaw_rate, -0.5, 0.5)


class FailsAt(Steer):
    def __init__(self, call: int) -> None:
        super().__init__()
        self.fail_at = call

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.calls + 1 == self.fail_at:
            raise RuntimeError("trainer-side failure")
        return super().act(obs)


def _setup(tmp_path: Path, name: str) -> tuple[ScenarioConfig, TrainConfig, Path]:
    scenario = config.load(ScenarioConfig, None, TINY)
    cfg = config.load(TrainConfig, None, ["observation='extended'", "learning_starts=50"])
    return scenario, cfg, tmp_path / name


def _collect(source_type: type, tmp_path: Path, name: str) -> tuple[list[dict], list]:
    """Per training step: the transitions the step added to the buffer, and its episodes."""
    scenario, cfg, run_dir = _setup(tmp_path, name)
    added, episodes = [], []
    buffer = ReplayBuffer(100_000, 10)
    with source_type(scenario, cfg, run_dir) as source:
        source.fill(buffer, cfg.learning_starts)
        added.append(dict(buffer.arrays()))
        policy = Steer()
        for _ in range(STEPS):
            before = len(buffer)
            episodes.append(list(source.step(buffer, policy)))
            added.append({k: v[before:].copy() for k, v in buffer.arrays().items()})
    return added, episodes


def test_actor_process_gives_the_same_transitions_one_step_later(tmp_path: Path) -> None:
    local, local_episodes = _collect(OnlineSource, tmp_path, "local")
    remote, remote_episodes = _collect(ActorProcessSource, tmp_path, "remote")
    # warm-up fill: identical; then step t's transitions arrive with step t + 1
    np.testing.assert_array_equal(remote[0]["obs"], local[0]["obs"])
    assert len(remote[1]["action"]) == 0
    n_transitions = 0
    for t in range(1, STEPS):
        for key in local[t]:
            np.testing.assert_array_equal(remote[t + 1][key], local[t][key], err_msg=key)
        n_transitions += len(local[t]["action"])
        assert remote_episodes[t] == local_episodes[t - 1]
    assert n_transitions > 200 and sum(map(len, local_episodes)) > 0
    # both left a complete, registered shard; the actor's has the one extra step
    local_shard = load_manifest(tmp_path / "local" / "dataset").shards[0]
    remote_shard = load_manifest(tmp_path / "remote" / "dataset").shards[0]
    assert remote_shard.steps == local_shard.steps + 1


def test_an_actor_failure_is_raised_in_the_trainer_as_one_line(tmp_path: Path) -> None:
    scenario, cfg, run_dir = _setup(tmp_path, "run")
    run_dir.mkdir()
    (run_dir / "dataset").write_text("not a folder")  # the actor cannot create its dataset
    with (
        pytest.raises(ActorError, match="simulator process: ") as err,
        ActorProcessSource(scenario, cfg, run_dir),
    ):
        pass
    assert "\n" not in str(err.value)


def test_a_trainer_failure_stops_the_actor_and_leaves_an_incomplete_shard(tmp_path: Path) -> None:
    scenario, cfg, run_dir = _setup(tmp_path, "run")
    buffer = ReplayBuffer(100_000, 10)
    source = ActorProcessSource(scenario, cfg, run_dir)
    with pytest.raises(RuntimeError, match="trainer-side failure"), source:
        source.fill(buffer, cfg.learning_starts)
        policy = FailsAt(call=30)
        while True:
            source.step(buffer, policy)
    assert not source._process.is_alive()
    shards = sorted((run_dir / "dataset" / "shards").iterdir())
    assert [p.name for p in shards] == ["shard_00000.incomplete.mcap"]
    assert load_manifest(run_dir / "dataset").shards == []


def test_an_online_run_resumes_with_a_new_shard(tmp_path: Path) -> None:
    from lcpipe.rl.checkpoint import load_checkpoint
    from lcpipe.rl.run import train_online

    scenario = config.load(ScenarioConfig, None, TINY)
    sets = ["observation='extended'", "learning_starts=50", "checkpoint_interval=100"]
    run = tmp_path / "run"
    train_online(config.load(TrainConfig, None, [*sets, "steps=100"]), scenario, run)
    report = train_online(
        config.load(TrainConfig, None, [*sets, "steps=200"]), scenario, run, resume=True
    )
    assert report["steps"] == 200 and load_checkpoint(run).step == 200
    shards = load_manifest(run / "dataset").shards
    assert [s.shard_index for s in shards] == [0, 1]
    assert all(s.steps > 100 for s in shards)
