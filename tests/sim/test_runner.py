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


def _foxglove(path):
    """(channel ids by topic, the decoded /road messages, the decoded first /scene message)."""
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: c.id for c in summary.channels.values()}
        road = [m[3] for m in reader.iter_decoded_messages(topics=["/road"])]
        scene = next(m[3] for m in reader.iter_decoded_messages(topics=["/scene"]))
    return channels, road, scene


def test_foxglove_shard_draws_the_configured_road_and_vehicles(tmp_path):
    sizes = ("traffic.vehicle_length_m=6.5", "traffic.vehicle_width_m=2.2")
    cfg = make_scenario(*TINY, "road.n_lanes=4", "road.lane_width_m=3.5", *sizes)
    path = tmp_path / "fox.mcap"
    counts = run_shard(ShardTask(cfg, 4, 1, path, "pd", foxglove=True))
    channels, road, scene = _foxglove(path)
    assert channels == {"/traffic": 1, "/agents": 2, "/events": 3, "/scene": 4, "/road": 5}
    ((entity,),) = (u.entities for u in road)
    assert entity.id == "road" and entity.lifetime.ToNanoseconds() == 0
    assert len(entity.lines) == 4 + 1  # n_lanes + 1: two edges, three boundaries
    for k, line in enumerate(entity.lines):
        xs = np.array([p.x for p in line.points])
        ys = np.array([p.y for p in line.points])
        np.testing.assert_array_equal(ys, k * 3.5)  # straight road: y = k · lane width
        assert xs[0] == 0.0 and xs[-1] >= cfg.road.length_m and np.all(np.diff(xs) > 0)
        assert all(p.z == 0.0 for p in line.points)
    assert entity.lines[0].thickness > entity.lines[1].thickness == entity.lines[3].thickness
    assert entity.lines[4].thickness == entity.lines[0].thickness  # both edges alike
    sizes = {(c.size.x, c.size.y) for e in scene.entities for c in e.cubes}
    assert sizes == {(6.5, 2.2)} and len(scene.entities) > 0
    data = read_shard(path, ("/traffic", "/agents", "/events"))
    assert data.complete and data.messages_read["/traffic"] == counts["steps"]
    assert data.summary["messages_scene"] == str(counts["steps"])
    assert data.summary["messages_road"] == "1"
    # byte-identical on a re-run
    again = tmp_path / "again.mcap"
    run_shard(ShardTask(cfg, 4, 1, again, "pd", foxglove=True))
    assert again.read_bytes() == path.read_bytes()


def test_foxglove_lane_lines_follow_a_curved_road(tmp_path):
    radius, width = 400.0, 3.75
    cfg = make_scenario(
        *TINY, "run.duration_s=1", f"road.curves=[{{start_m=0, length_m=300, radius_m={radius}}}]"
    )
    path = tmp_path / "curve.mcap"
    run_shard(ShardTask(cfg, 0, 0, path, "pd", foxglove=True))
    _, (update,), _ = _foxglove(path)
    lines = update.entities[0].lines
    assert len(lines) == cfg.road.n_lanes + 1
    for k, line in enumerate(lines):
        xy = np.array([(p.x, p.y) for p in line.points])
        # the first 300 m of arc: a left turn about (0, R); the line at offset d has radius R - d
        s = np.arange(len(xy)) * 5.0
        on_arc = xy[s <= 300.0]
        r = np.hypot(on_arc[:, 0], on_arc[:, 1] - radius)
        np.testing.assert_allclose(r, radius - k * width, atol=1e-3)
        assert on_arc[-1, 1] > 100.0  # it really bends (about R·(1 - cos 0.75) ≈ 107 m)


def _steer_right(cfg, rng):
    class SteerRight:
        name = "steer-right"

        def act(self, fields):
            return np.full(len(fields["speed_mps"]), -0.2)

    return SteerRight()


@pytest.mark.parametrize("factory", [baseline_policy, _steer_right])
def test_shard_counts_count_each_lane_change_once(tmp_path, factory):
    cfg = make_scenario(*TINY)
    counts = run_shard(ShardTask(cfg, 4, 1, tmp_path / "s.mcap", "x", factory))
    rows = read_shard(tmp_path / "s.mcap", ("/agents",)).columns["/agents"]
    finals = rows["final"] & (rows["kind"] == 0)
    assert counts["lane_changes_total"] == int(np.count_nonzero(finals))
    if factory is _steer_right:
        assert counts["lane_changes"]["collided"] > 0  # driven off the road
