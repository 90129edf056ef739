"""read_shard: exact round trips; truncated and corrupt shards recovered, never a crash."""

from __future__ import annotations

import struct
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from lcpipe.data import TOPICS, read_shard
from lcpipe.data.writer import CHANNEL_IDS
from lcpipe.errors import DataFormatError

from .conftest import expected_columns, make_steps, write_steps

TOPIC_OF = {c: t for t, c in CHANNEL_IDS.items()}


def assert_columns_equal(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for name, values in want.items():
        assert got[name].dtype == values.dtype, name
        assert np.array_equal(got[name], values), name


def chunk_layout(path) -> list[tuple[int, int, dict[str, list[int]]]]:
    """(start, end, topic → step numbers of its messages) of each chunk, in file order."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    layout = []
    for index, chunk in zip(indexes, chunks, strict=True):
        steps: dict[str, list[int]] = defaultdict(list)
        for record in breakup_chunk(chunk):
            if isinstance(record, Message):
                steps[TOPIC_OF[record.channel_id]].append(round(record.log_time / 1e8))
        start = index.chunk_start_offset
        layout.append((start, start + index.chunk_length, dict(steps)))
    return layout


def test_round_trip_every_field(tmp_path, steps):
    path = write_steps(tmp_path / "s.mcap", steps, chunk_size=4096)
    data = read_shard(path, topics=TOPICS)
    assert data.complete and not data.recovered and data.warning is None
    assert data.bytes_unreadable == 0 and data.bad_chunks == 0
    assert data.messages_read == {t: len(steps) for t in TOPICS}
    assert data.metadata["config_hash"] and data.metadata["format_version"] == "1"
    assert data.summary is not None and data.summary["complete"] == "true"
    for topic in TOPICS:
        assert_columns_equal(data.columns[topic], expected_columns(steps, topic))
    # the default reads the agents only, identically
    agents = read_shard(path)
    assert list(agents.columns) == ["/agents"]
    assert_columns_equal(agents.columns["/agents"], expected_columns(steps, "/agents"))


def test_empty_shard_has_typed_empty_columns(tmp_path):
    path = write_steps(tmp_path / "s.mcap", [])
    data = read_shard(path, topics=TOPICS)
    assert data.complete and data.messages_read == dict.fromkeys(TOPICS, 0)
    for topic, spec in TOPICS.items():
        assert {k: v.dtype for k, v in data.columns[topic].items()} == {
            **{f.name: f.dtype for f in spec.columns},
            "step": np.dtype(np.uint64),
            "time_s": np.dtype(np.float64),
        }


def _expected_from_layout(steps, layout, keep):
    """Columns per topic built from the steps of the chunks ``keep`` selects."""
    by_step = {s[0]: s for s in steps}
    out = {}
    for topic in TOPICS:
        kept = [k for i, (_, _, c) in enumerate(layout) if keep(i) for k in c.get(topic, [])]
        assert kept == sorted(kept)
        out[topic] = expected_columns([by_step[k] for k in kept], topic)
    return out


def test_truncated_shard_recovers_exactly_the_complete_chunks(tmp_path):
    steps = make_steps(40)
    path = write_steps(tmp_path / "s.mcap", steps, chunk_size=2048)
    layout = chunk_layout(path)
    assert len(layout) >= 8
    blob = path.read_bytes()
    cuts = {int(c) for c in np.linspace(0, len(blob) - 1, 20)}
    cuts |= {layout[2][1], layout[2][1] - 1, layout[-1][1], len(blob) - 8, 5}
    cut_path = tmp_path / "cut.mcap"
    for cut in sorted(cuts):
        cut_path.write_bytes(blob[:cut])
        data = read_shard(cut_path, topics=TOPICS)
        assert not data.complete and data.recovered, cut
        assert data.warning is not None and str(cut_path) in data.warning
        want = _expected_from_layout(steps, layout, lambda i, cut=cut: layout[i][1] <= cut)
        for topic in TOPICS:
            assert_columns_equal(data.columns[topic], want[topic])
            n_msgs = sum(len(c.get(topic, [])) for _, e, c in layout if e <= cut)
            assert data.messages_read[topic] == n_msgs, (cut, topic)
            assert f"{n_msgs} {topic}" in data.warning
        if cut > 64:  # past the header and the lcpipe.shard metadata record
            assert data.metadata["seed"] == "7"


def test_bit_flip_in_a_chunk_skips_that_chunk(tmp_path):
    steps = make_steps(40)
    path = write_steps(tmp_path / "s.mcap", steps, chunk_size=2048)
    layout = chunk_layout(path)
    victim = next(i for i, (_, _, c) in enumerate(layout) if "/agents" in c and i > 2)
    start, end, _ = layout[victim]
    blob = bytearray(path.read_bytes())
    blob[(start + end) // 2] ^= 0x04
    path.write_bytes(bytes(blob))
    data = read_shard(path, topics=TOPICS)
    assert not data.complete and data.recovered and data.bad_chunks == 1
    assert data.bytes_unreadable == end - start
    assert data.warning is not None and "CRC" in data.warning and str(path) in data.warning
    want = _expected_from_layout(steps, layout, lambda i: i != victim)
    for topic in TOPICS:
        assert_columns_equal(data.columns[topic], want[topic])


def test_corrupt_chunk_length_is_resynchronised_in_a_truncated_file(tmp_path):
    steps = make_steps(40)
    path = write_steps(tmp_path / "s.mcap", steps, chunk_size=2048)
    layout = chunk_layout(path)
    victim = len(layout) // 2
    blob = bytearray(path.read_bytes())
    struct.pack_into("<Q", blob, layout[victim][0] + 1, 2**40)  # absurd record length
    path.write_bytes(bytes(blob[: layout[-1][1]]))  # and no footer: linear recovery
    data = read_shard(path, topics=TOPICS)
    assert data.recovered and not data.complete
    want = _expected_from_layout(steps, layout, lambda i: i != victim)
    for topic in TOPICS:
        assert_columns_equal(data.columns[topic], want[topic])


def test_lost_first_chunk_falls_back_on_the_channel_order(tmp_path):
    steps = make_steps(40)
    path = write_steps(tmp_path / "s.mcap", steps, chunk_size=2048)
    layout = chunk_layout(path)
    blob = bytearray(path.read_bytes())
    blob[(layout[0][0] + layout[0][1]) // 2] ^= 0x10  # the chunk with the channel records
    path.write_bytes(bytes(blob[: len(blob) - 20]))
    data = read_shard(path, topics=TOPICS)
    assert data.recovered and data.warning is not None and "channel order" in data.warning
    want = _expected_from_layout(steps, layout, lambda i: i != 0)
    for topic in TOPICS:
        assert_columns_equal(data.columns[topic], want[topic])


def test_garbage_never_crashes(tmp_path):
    path = write_steps(tmp_path / "s.mcap", make_steps(20), chunk_size=2048)
    blob = bytearray(path.read_bytes())
    rng = np.random.default_rng(0)
    target = tmp_path / "bad.mcap"
    for _ in range(30):
        bad = bytearray(blob)
        for at in rng.integers(80, len(bad), 3):
            bad[at] = int(rng.integers(0, 256))
        target.write_bytes(bytes(bad[: int(rng.integers(len(bad) // 2, len(bad) + 1))]))
        data = read_shard(target, topics=TOPICS)
        assert all(data.messages_read[t] <= 20 for t in TOPICS)


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_bytes(b"this is not an MCAP file at all")
    with pytest.raises(DataFormatError, match=r"notes\.mcap.*not an MCAP"):
        read_shard(path)
    path.write_bytes(b"PK\x03")
    with pytest.raises(DataFormatError, match="not an MCAP"):
        read_shard(path)


def _foreign_mcap(path, metadata: dict[str, str] | None) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        if metadata is not None:
            w.add_metadata("lcpipe.shard", metadata)
        w.finish()


def test_unknown_format_version_is_refused(tmp_path):
    path = tmp_path / "future.mcap"
    _foreign_mcap(path, {"format_version": "2"})
    with pytest.raises(DataFormatError, match=r"future\.mcap.*format_version '2'.*upgrade lcpipe"):
        read_shard(path)
    blob = path.read_bytes()
    path.write_bytes(blob[:-30])  # also on the recovery path
    with pytest.raises(DataFormatError, match="upgrade lcpipe"):
        read_shard(path)


def test_mcap_that_is_not_a_shard_is_refused(tmp_path):
    path = tmp_path / "other.mcap"
    _foreign_mcap(path, None)
    with pytest.raises(DataFormatError, match=r"other\.mcap.*not an lcpipe shard"):
        read_shard(path)


def test_unknown_topic(tmp_path, shard_factory):
    with pytest.raises(ValueError, match="/agent"):
        read_shard(shard_factory(), topics=["/agent"])


def test_python_walker_agrees_with_the_bytes_twin():
    from lcpipe.data import MESSAGES, encode_step
    from lcpipe.data.reader import _TopicColumns

    from .conftest import random_columns

    rng = np.random.default_rng(5)
    for spec in MESSAGES:
        acc = _TopicColumns(spec)
        for n in (0, 1, 9, 200):
            data = encode_step(spec, n, n * 0.5, random_columns(spec, n, rng))
            step, time_s, starts, stops = acc._walk(data, 0, len(data))
            twin = acc.raw.FromString(data)
            assert (step, time_s) == (twin.step, twin.time_s)
            walked = tuple(data[a:z] if z >= 0 else b"" for a, z in zip(starts, stops, strict=True))
            assert walked == acc.get_payloads(twin)


def _shard_with_messages(path, messages: dict[str, list[bytes]]) -> None:
    """A shard written with the stock writer from given message payloads."""
    from lcpipe.data import schema_data

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channels = {}
        for topic, spec in TOPICS.items():
            sid = w.register_schema(spec.full_name, "protobuf", schema_data(topic))
            channels[topic] = w.register_channel(topic, "protobuf", sid)
        w.add_metadata("lcpipe.shard", {"format_version": "1"})
        for k in range(len(messages["/agents"])):
            for topic, payloads in messages.items():
                w.add_message(channels[topic], k * 100_000_000, payloads[k], k * 100_000_000)
        w.add_metadata("lcpipe.shard_summary", {"complete": "true"})
        w.finish()


def test_unknown_fields_are_skipped(tmp_path):
    from lcpipe.data import encode_step
    from lcpipe.data.encode import varint_bytes

    steps = make_steps(20)
    unknown = varint_bytes(99 << 3) + varint_bytes(12345) + varint_bytes((98 << 3) | 2) + b"\x02ab"
    messages = {
        topic: [encode_step(TOPICS[topic], s[0], s[1], s[i]) + unknown for s in steps]
        for i, topic in enumerate(TOPICS, start=2)
    }
    path = tmp_path / "future-fields.mcap"
    _shard_with_messages(path, messages)
    data = read_shard(path, topics=TOPICS)
    assert data.complete
    for topic in TOPICS:
        assert_columns_equal(data.columns[topic], expected_columns(steps, topic))


def test_inconsistent_row_counts_are_a_format_error(tmp_path):
    from lcpipe.data import AGENTS, encode_step
    from lcpipe.data.encode import varint_bytes

    from .conftest import random_columns

    good = random_columns(AGENTS, 3, np.random.default_rng(0))
    whole = encode_step(AGENTS, 0, 0.0, good)
    tag = varint_bytes((AGENTS.columns[-1].number << 3) | 2)  # the last field, 'collided'
    bad = whole[: whole.rindex(tag)] + tag + b"\x02\x01\x00"  # 2 rows where the others have 3
    path = tmp_path / "bad.mcap"
    _shard_with_messages(path, {"/traffic": [b""], "/agents": [bad], "/events": [b""]})
    with pytest.raises(DataFormatError, match=r"bad\.mcap.*collided has 2 rows"):
        read_shard(path)
