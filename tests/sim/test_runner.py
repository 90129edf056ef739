"""Shards: every step logged, byte-identical for the same seed, interruptions leave valid files."""

import hashlib

import numpy as np
import pytest
from mcap.reader import make_reader

from lcpipe.data.reader import read_shard
from lcpipe.data.schemas import AGENTS, EVENTS, TRAFFIC
from lcpipe.errors import DatasetError
from lcpipe.sim.runner import (
    ShardTask,
    baseline_policy,
    run_shard,
    shard_generators,
    simulate_dataset,
)
from lcpipe.sim.world import Simulator
from tests.conftest import TINY, make_scenario


def in_memory(cfg, seed, shard):
    sim_seed, rng = shard_generators(seed, shard)
    sim = Simulator(cfg, sim_seed, baseline_policy(cfg, rng))
    for _ in range(round(cfg.run.warmup_s / cfg.run.dt_s)):
        sim.step(commands=False)
    n = round(cfg.run.duration_s / cfg.run.dt_s)
    return [sim.step(close=i == n - 1) for i in range(n)]


def test_every_logged_field_of_every_step_equals_the_simulator(tmp_path):
    cfg = make_scenario(*TINY)
    path = tmp_path / "s.mcap"
    counts = run_shard(ShardTask(cfg, 4, 1, path, "pd"))
    records = in_memory(cfg, 4, 1)
    data = read_shard(path, ("/traffic", "/agents", "/events"))
    assert data.complete and not data.recovered
    assert counts["steps"] == len(records)
    for topic in ("/traffic", "/agents", "/events"):
        assert data.messages_read[topic] == len(records)  # one message per topic per step
    for spec, attr in ((TRAFFIC, "traffic"), (AGENTS, "agents"), (EVENTS, "events")):
        logged = data.columns[spec.topic]
        for field in spec.columns:
            held = np.concatenate([getattr(r, attr)[field.name] for r in records])
            np.testing.assert_array_equal(logged[field.name], held.astype(field.dtype), field.name)
        steps = np.concatenate([np.full(len(getattr(r, attr)["world"]), r.step) for r in records])
        np.testing.assert_array_equal(logged["step"], steps)
    assert counts["lane_changes"]["completed"] > 10


def test_same_config_and_seed_give_byte_identical_shards(tmp_path):
    cfg = make_scenario(*TINY)
    digests = []
    for k in range(2):
        path = tmp_path / f"s{k}.mcap"
        run_shard(ShardTask(cfg, 9, 0, path, "pd"))
        digests.append(hashlib.sha256(path.read_bytes()).hexdigest())
    other = tmp_path / "other.mcap"
    run_shard(ShardTask(cfg, 10, 0, other, "pd"))
    assert digests[0] == digests[1]
    assert hashlib.sha256(other.read_bytes()).hexdigest() != digests[0]


def _failing_policy(cfg, rng, fail_after=150):
    """A behaviour policy that raises after some calls (an interrupted run)."""
    base = baseline_policy(cfg, rng)

    class Failing:
        name = "failing"
        calls = 0

        def act(self, fields):
            Failing.calls += 1
            if Failing.calls > fail_after:
                raise KeyboardInterrupt("stopped by the test")
            return base.act(fields)

    return Failing()


def test_interrupted_run_leaves_only_valid_files_under_final_names(tmp_path):
    cfg = make_scenario(*TINY, "run.duration_s=60")
    out = tmp_path / "ds"
    with pytest.raises(DatasetError, match="interrupted") as err:
        simulate_dataset(cfg, out, shards=1, workers=1, policy_factory=_failing_policy)
    assert "kept 0 complete shard" in str(err.value)
    shards = out / "shards"
    assert not list(shards.glob("shard_00000.mcap"))  # nothing under the final name
    assert not list(shards.glob("*.tmp"))
    (incomplete,) = shards.glob("*.incomplete.mcap")
    with open(incomplete, "rb") as fh:  # a valid MCAP file the stock reader opens
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics.message_count > 0
    data = read_shard(incomplete, ("/agents",))
    assert not data.complete and data.summary["complete"] == "false"
