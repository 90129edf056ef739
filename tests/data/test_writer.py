"""ShardWriter: stock-readable files, deterministic bytes, always-finished files."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from lcpipe.data import TOPICS, SceneOptions, ShardWriter, read_shard
from lcpipe.data.writer import CHANNEL_IDS, CHUNK_GROUPS, incomplete_path, temp_path

from .conftest import make_steps, shard_metadata, write_steps


def test_stock_reader_decodes_every_message(tmp_path, steps):
    path = write_steps(tmp_path / "s.mcap", steps, chunk_size=4096)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert {c.topic: c.id for c in summary.channels.values()} == {
            t: CHANNEL_IDS[t] for t in TOPICS
        }
        assert {s.name for s in summary.schemas.values()} == {m.full_name for m in TOPICS.values()}
        assert all(s.encoding == "protobuf" for s in summary.schemas.values())
        for index, topic in enumerate(TOPICS, start=2):
            spec = TOPICS[topic]
            decoded = list(reader.iter_decoded_messages(topics=[topic]))
            assert len(decoded) == len(steps)
            for (_, _, message, proto), step in zip(decoded, steps, strict=True):
                assert message.log_time == message.publish_time == round(step[1] * 1e9)
                assert proto.step == step[0] and proto.time_s == step[1]
                arrays = step[index]
                for f in spec.columns:
                    want = np.asarray(arrays.get(f.name, np.empty(0)), f.dtype)
                    assert np.array_equal(np.asarray(getattr(proto, f.name), f.dtype), want)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["lcpipe.shard"] == {"format_version": "1", "lcpipe_version": "0.1.0"} | (
        shard_metadata()
    )
    assert meta["lcpipe.shard_summary"]["complete"] == "true"
    assert meta["lcpipe.shard_summary"]["steps"] == str(len(steps))


def test_summary_counts(tmp_path, steps):
    path = write_steps(tmp_path / "s.mcap", steps)
    summary = read_shard(path, topics=()).summary
    assert summary is not None
    for i, topic in enumerate(TOPICS, start=2):
        key = topic.strip("/")
        assert summary[f"messages_{key}"] == str(len(steps))
        rows = sum(len(next(iter(s[i].values()))) if s[i] else 0 for s in steps)
        assert summary[f"rows_{key}"] == str(rows)
    episodes = sum(int(np.count_nonzero(s[3]["step_index"] == 0)) for s in steps if s[3])
    assert summary["episodes"] == str(episodes)


def test_same_inputs_give_identical_bytes(tmp_path):
    a = write_steps(tmp_path / "a.mcap", make_steps(seed=3), chunk_size=2048)
    b = write_steps(tmp_path / "b.mcap", make_steps(seed=3), chunk_size=2048)
    assert a.read_bytes() == b.read_bytes()
    # metadata key order does not matter either
    meta = dict(reversed(list(shard_metadata().items())))
    with ShardWriter(tmp_path / "c.mcap", meta, chunk_size=2048) as w:
        for s in make_steps(seed=3):
            w.write_step(*s)
    assert (tmp_path / "c.mcap").read_bytes() == a.read_bytes()


def test_topics_get_chunks_of_their_own(tmp_path, steps):
    path = write_steps(tmp_path / "s.mcap", make_steps(90), chunk_size=4096)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    groups = {frozenset(c.message_index_offsets) for c in summary.chunk_indexes}
    assert groups <= {frozenset({1}), frozenset({2, 3}), frozenset({2}), frozenset({3})}
    assert len(summary.chunk_indexes) > 4


def test_writes_to_a_temporary_name_until_finished(tmp_path):
    path = tmp_path / "shards" / "s.mcap"
    with ShardWriter(path, shard_metadata()) as w:
        w.write_step(*make_steps(1)[0])
        assert temp_path(path).exists() and not path.exists()
    assert path.exists() and not temp_path(path).exists()


def test_exception_finishes_the_file_as_incomplete(tmp_path, steps):
    path = tmp_path / "s.mcap"
    with pytest.raises(KeyboardInterrupt), ShardWriter(path, shard_metadata(), 2048) as w:
        for s in steps[:10]:
            w.write_step(*s)
        raise KeyboardInterrupt
    assert not path.exists() and not temp_path(path).exists()
    broken = incomplete_path(path)
    assert broken.name == "s.incomplete.mcap"
    data = read_shard(broken, topics=TOPICS)
    assert data.summary is not None and data.summary["complete"] == "false"
    assert not data.complete and not data.recovered and "did not finish" in (data.warning or "")
    assert data.messages_read == {t: 10 for t in TOPICS}
    with open(broken, "rb") as f:  # still a valid MCAP for the stock reader
        assert sum(1 for _ in make_reader(f).iter_messages()) == 30
    # a clean re-run replaces the stale incomplete file
    write_steps(path, steps)
    assert path.exists() and not broken.exists()


def test_write_step_checks_its_inputs(tmp_path):
    s = make_steps(3)
    with ShardWriter(tmp_path / "s.mcap", shard_metadata()) as w:
        w.write_step(*s[2])
        with pytest.raises(ValueError, match="back in time"):
            w.write_step(*s[1])
        with pytest.raises(ValueError, match="negative"):
            w.write_step(5, -1.0, {}, {}, {})
        w.write_step(3, s[2][1], {}, {}, {})  # equal times are fine
    with pytest.raises(RuntimeError):
        w.write_step(*s[0])
    with pytest.raises(TypeError, match="seed"):
        ShardWriter(tmp_path / "x.mcap", {"seed": 7})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match="format_version"):
        ShardWriter(tmp_path / "x.mcap", {"format_version": "2"})


def test_foxglove_scene_topic(tmp_path, steps):
    path = tmp_path / "scene.mcap"
    with ShardWriter(path, shard_metadata(), chunk_size=4096, foxglove=True) as w:
        for s in steps:
            w.write_step(*s)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(topics=["/scene"]))
    assert len(decoded) == len(steps)
    for (schema, _, message, scene), step in zip(decoded, steps, strict=True):
        assert schema.name == "foxglove.SceneUpdate"
        traffic = step[2]
        assert [d.type for d in scene.deletions] == [1]  # ALL older entities
        assert len(scene.entities) == len(traffic["x_m"])
        by_id = {e.id: e for e in scene.entities}
        for i in range(len(traffic["x_m"])):
            e = by_id[f"w{traffic['world'][i]}-v{traffic['vehicle_id'][i]}"]
            assert e.frame_id == "world"
            stamp = e.timestamp.seconds * 10**9 + e.timestamp.nanos
            assert stamp == message.log_time
            pose = e.cubes[0].pose
            assert pose.position.x == float(traffic["x_m"][i])
            assert pose.position.y == float(traffic["y_m"][i])
            yaw = 2 * np.arctan2(pose.orientation.z, pose.orientation.w)
            assert np.isclose(np.angle(np.exp(1j * (yaw - traffic["yaw_rad"][i]))), 0, atol=1e-9)
            size = e.cubes[0].size
            assert (size.x, size.y, size.z) == (4.5, 1.8, 1.5)  # foxglove=True: the defaults
            assert pose.position.z == 0.75
    data = read_shard(path, topics=TOPICS)  # the scene topics do not disturb the reader
    assert data.complete and data.messages_read == {t: len(steps) for t in TOPICS}
    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics  # type: ignore[union-attr]
    assert stats is not None
    assert stats.channel_message_counts == {1: len(steps), 2: len(steps), 3: len(steps)} | {
        4: len(steps),
        5: 1,  # /road: one message
    }
    assert data.summary is not None
    assert data.summary["steps"] == data.summary["messages_scene"] == str(len(steps))
    assert data.summary["messages_road"] == data.summary["rows_road"] == "1"


def _decoded(path, topic):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c.id for c in summary.channels.values()}
        return channels, list(reader.iter_decoded_messages(topics=[topic]))


def test_foxglove_road_topic_and_vehicle_size(tmp_path, steps):
    lines = [(np.linspace(0.0, 200.0, 41), np.full(41, k * 3.5)) for k in range(4)]
    options = SceneOptions(vehicle_length_m=6.2, vehicle_width_m=2.3, lane_lines=lines)
    path = tmp_path / "scene.mcap"
    with ShardWriter(path, shard_metadata(), chunk_size=4096, foxglove=options) as w:
        for s in steps:
            w.write_step(*s)
    channels, road = _decoded(path, "/road")
    assert channels == {**{t: CHANNEL_IDS[t] for t in TOPICS}, "/scene": 4, "/road": 5}
    assert CHUNK_GROUPS[-1] == ("/scene", "/road")
    ((schema, _, message, update),) = road  # one message, at the first step
    assert schema.name == "foxglove.SceneUpdate"
    assert message.log_time == round(steps[0][1] * 1e9) and not update.deletions
    (entity,) = update.entities
    assert (entity.id, entity.frame_id) == ("road", "world")
    assert entity.HasField("lifetime") and entity.lifetime.ToNanoseconds() == 0  # forever
    assert not entity.cubes and len(entity.lines) == 4
    for k, (line, (x, y)) in enumerate(zip(entity.lines, lines, strict=True)):
        assert line.type == 0  # LINE_STRIP
        assert not line.scale_invariant and not line.colors and not line.indices
        assert (line.pose.orientation.w, line.pose.position.x) == (1.0, 0.0)
        assert [p.x for p in line.points] == x.tolist()
        assert [p.y for p in line.points] == y.tolist()
        assert all(p.z == 0.0 for p in line.points)
        edge = k in (0, 3)
        assert line.thickness == (0.25 if edge else 0.12)
        assert (line.color.r, line.color.a) == ((1.0, 1.0) if edge else (0.6, 1.0))
    _, scene = _decoded(path, "/scene")
    assert len(scene) == len(steps)
    cubes = [c for *_, u in scene for e in u.entities for c in e.cubes]
    assert len(cubes) == sum(len(s[2]["x_m"]) for s in steps) > 0
    assert {(c.size.x, c.size.y, c.size.z) for c in cubes} == {(6.2, 2.3, 1.5)}
    assert {c.pose.position.z for c in cubes} == {0.75}
    # deterministic bytes; a writer without steps writes no road message
    again = tmp_path / "again.mcap"
    with ShardWriter(again, shard_metadata(), chunk_size=4096, foxglove=options) as w:
        for s in steps:
            w.write_step(*s)
    assert again.read_bytes() == path.read_bytes()
    with ShardWriter(tmp_path / "empty.mcap", shard_metadata(), foxglove=options):
        pass
    assert _decoded(tmp_path / "empty.mcap", "/road")[1] == []


def test_scene_options_are_checked():
    with pytest.raises(ValueError, match="vehicle_width_m"):
        SceneOptions(vehicle_width_m=0.0)
    with pytest.raises(ValueError, match=r"lane_lines\[1\]"):
        SceneOptions(lane_lines=[(np.zeros(3), np.zeros(3)), (np.zeros(3), np.zeros(2))])
    assert SceneOptions().vehicle_size_m == (4.5, 1.8, 1.5)
