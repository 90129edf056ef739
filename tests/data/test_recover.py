"""recover: damaged shards rewritten from exactly their intact chunks, episode-aware, recorded."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from lcpipe.config import RewardConfig
from lcpipe.data import (
    TOPICS,
    SceneOptions,
    ShardWriter,
    load_manifest,
    read_shard,
    verify_dataset,
)
from lcpipe.data.dataset import sha256_file
from lcpipe.data.episodes import episode_table
from lcpipe.data.inspect import dataset_info
from lcpipe.data.recover import recover, rewrite, salvage
from lcpipe.data.transitions import load_transitions
from lcpipe.data.writer import CHANNEL_IDS
from lcpipe.errors import DataFormatError, DatasetError
from tests.conftest import TINY, make_scenario

from . import tiny
from .conftest import make_steps, shard_metadata, write_steps
from .test_reader import _expected_from_layout, assert_columns_equal, chunk_layout


@pytest.fixture(scope="module")
def chunky(tmp_path_factory):
    """A tiny simulated dataset whose shards have small chunks."""
    return tiny.rechunk(tiny.simulate(tmp_path_factory.mktemp("rec") / "chunky"))


def _stock_messages(path) -> dict[str, int]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = summary.statistics.channel_message_counts
        return {summary.channels[c].topic: n for c, n in counts.items()}


def test_cut_shards_recover_exactly_their_complete_chunks(tmp_path):
    steps = make_steps(40)
    path = write_steps(tmp_path / "s.mcap", steps, chunk_size=2048)
    layout = chunk_layout(path)
    blob = path.read_bytes()
    cuts = {int(c) for c in np.linspace(layout[0][0], len(blob) - 1, 15)}
    cuts |= {layout[2][1], layout[2][1] - 1, layout[-1][1], len(blob) - 8}
    cut = tmp_path / "cut.mcap"
    for offset in sorted(cuts):
        cut.write_bytes(blob[:offset])
        out = tmp_path / "fixed.mcap"
        (report,) = recover(cut, out=out)
        data = read_shard(out, topics=TOPICS)
        assert not data.recovered and data.bad_chunks == 0, offset  # a valid file now
        assert data.summary is not None and data.summary["recovered"] == "true"
        assert data.warning is not None and "recovered shard" in data.warning
        want = _expected_from_layout(steps, layout, lambda i, c=offset: layout[i][1] <= c)
        for topic in TOPICS:
            assert_columns_equal(data.columns[topic], want[topic])
            n = sum(len(c.get(topic, [])) for _, e, c in layout if e <= offset)
            assert report.kept_messages[topic] == n == data.messages_read[topic], (offset, topic)
        assert _stock_messages(out) == {t: n for t, n in report.kept_messages.items() if n}
        partial = episode_table(data.columns["/agents"])
        ids = partial["episode_id"][partial["partial"]].tolist()
        assert report.partial_episodes == ids
        assert data.summary["partial_episodes"] == ",".join(map(str, ids))
        assert data.metadata == read_shard(path, ()).metadata


def test_a_shard_cut_before_its_metadata_cannot_be_recovered(tmp_path):
    path = write_steps(tmp_path / "s.mcap", make_steps(5))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:40])
    with pytest.raises(DataFormatError, match="cannot be recovered"):
        recover(cut)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(DataFormatError, match="not an MCAP file"):
        recover(tmp_path / "junk.mcap")
    with pytest.raises(DatasetError, match="no such"):
        recover(tmp_path / "nowhere.mcap")


def test_recover_a_truncated_dataset_shard(chunky, tmp_path):
    folder = tiny.copy(chunky, tmp_path / "ds")
    entry = load_manifest(folder).shards[1]
    shard = folder / entry.file
    blob = shard.read_bytes()
    shard.write_bytes(blob[: int(len(blob) * 0.6)])
    assert verify_dataset(folder)
    before, before_report = load_transitions([folder], "extended", RewardConfig())

    (report,) = recover(folder)
    assert report.action == "rewritten" and report.path == shard
    for topic in TOPICS:  # exactly: what was kept plus what was lost is what the shard held
        assert report.kept_messages[topic] + report.lost_messages[topic] == entry.messages[topic]
    assert report.lost_messages["/agents"] > 0 and report.partial_episodes
    assert report.episodes_kept + len(report.partial_episodes) + report.episodes_lost == (
        entry.episodes
    )
    assert (shard.with_name(shard.name + ".orig")).read_bytes() == blob[: int(len(blob) * 0.6)]
    assert verify_dataset(folder) == []
    new = load_manifest(folder).shards[1]
    assert new.recovered and new.partial_episodes == report.partial_episodes
    assert new.sha256 == sha256_file(shard) and new.size_bytes == shard.stat().st_size
    assert new.messages == {t: report.kept_messages[t] for t in TOPICS}
    assert new.stats["partial_lane_changes"] <= len(new.partial_episodes)
    assert load_manifest(folder).dataset_id != load_manifest(chunky).dataset_id

    # the replay loader reads the same transitions and still counts the cut episodes
    after, after_report = load_transitions([folder], "extended", RewardConfig())
    for split in ("train", "eval"):
        for key, values in before[split].items():
            assert np.array_equal(after[split][key], values), (split, key)
    assert after_report.cut_episodes == before_report.cut_episodes
    assert after_report.cut_episodes == len(report.partial_episodes)
    assert after_report.recovered_shards == 1 and "recovered shard" in after_report.warnings[0]
    # a second run finds nothing to do
    assert recover(folder) == []


def test_recover_a_bit_flip(chunky, tmp_path):
    folder = tiny.copy(chunky, tmp_path / "ds")
    entry = load_manifest(folder).shards[0]
    shard = folder / entry.file
    layout = chunk_layout(shard)
    victim = next(i for i, (_, _, c) in enumerate(layout) if "/agents" in c and i > 2)
    start, end, topics = layout[victim]
    blob = bytearray(shard.read_bytes())
    blob[(start + end) // 2] ^= 0x10
    shard.write_bytes(bytes(blob))
    problems = "\n".join(verify_dataset(folder))
    assert "sha256" in problems and "CRC" in problems
    (report,) = recover(folder, keep_original=False)
    assert report.chunks_lost == 1
    assert report.lost_messages == {t: len(topics.get(t, [])) for t in TOPICS}
    assert verify_dataset(folder) == []
    assert not list(folder.glob("shards/*.orig"))


def test_recover_adds_an_interrupted_shard(chunky, tmp_path):
    folder = tiny.copy(chunky, tmp_path / "ds")
    metadata, steps = tiny.per_step(folder / "shards" / "shard_00000.mcap")
    metadata = metadata | {"shard_index": "2", "seed": "5"}
    path = folder / "shards" / "shard_00002.mcap"
    with pytest.raises(KeyboardInterrupt), ShardWriter(path, metadata, chunk_size=8192) as w:
        for step in steps[:120]:
            w.write_step(*step)
        raise KeyboardInterrupt
    leftover = folder / "shards" / "shard_00002.incomplete.mcap"
    assert leftover.exists() and "unfinished shard" in "\n".join(verify_dataset(folder))
    (report,) = recover(folder)
    assert report.action == "added" and report.path == path
    assert report.lost_messages == dict.fromkeys(TOPICS, 0)  # its summary says what it held
    assert report.kept_messages == dict.fromkeys(TOPICS, 120) and report.steps == 120
    running = episode_table(read_shard(path).columns["/agents"])
    assert report.partial_episodes == running["episode_id"][running["partial"]].tolist()
    assert report.partial_episodes  # episodes running when it was interrupted
    manifest = load_manifest(folder)
    entry = manifest.shards[2]
    assert (entry.shard_index, entry.seed, entry.recovered) == (2, 5, True)
    assert verify_dataset(folder) == []
    assert not leftover.exists() and leftover.with_name(leftover.name + ".orig").exists()


def test_recover_refuses_a_foreign_shard(chunky, tmp_path):
    folder = tiny.copy(chunky, tmp_path / "ds")
    metadata, steps = tiny.per_step(folder / "shards" / "shard_00000.mcap")
    path = folder / "shards" / "shard_00003.mcap"
    meta = metadata | {"shard_index": "3", "config_hash": "f" * 64}
    with pytest.raises(RuntimeError), ShardWriter(path, meta) as w:
        w.write_step(*steps[0])
        raise RuntimeError("boom")
    with pytest.raises(DatasetError, match="not this dataset's shard"):
        recover(folder)
    data = json.loads((folder / "manifest.json").read_text())
    assert len(data["shards"]) == 2


def test_recover_one_shard_of_a_dataset(chunky, tmp_path):
    folder = tiny.copy(chunky, tmp_path / "ds")
    shard = folder / "shards" / "shard_00000.mcap"
    (report,) = recover(shard)
    assert report.action == "intact"
    blob = shard.read_bytes()
    shard.write_bytes(blob[: len(blob) // 2])
    (report,) = recover(shard)
    assert report.action == "rewritten" and verify_dataset(folder) == []
    leftover = folder / "shards" / "shard_00001.incomplete.mcap"
    leftover.write_bytes((folder / "shards" / "shard_00001.mcap").read_bytes())
    with pytest.raises(DatasetError, match=r"already lists shards/shard_00001\.mcap"):
        recover(leftover)
    with pytest.raises(DatasetError, match="recovered in place"):
        recover(shard, out=tmp_path / "x.mcap")


def _stock_decoded(path) -> dict[str, list]:
    """Every message decoded by the stock reader, by topic (channel ids checked)."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert all(CHANNEL_IDS[c.topic] == c.id for c in summary.channels.values())
        out: dict[str, list] = {c.topic: [] for c in summary.channels.values()}
        for _, channel, _, proto in reader.iter_decoded_messages():
            out[channel.topic].append(proto)
    return out


def test_cut_foxglove_shards_keep_their_scene_and_road(tmp_path):
    steps = make_steps(40)
    lines = [(np.linspace(0.0, 500.0, 101), np.full(101, k * 3.75)) for k in range(3)]
    path = tmp_path / "s.mcap"
    with ShardWriter(path, shard_metadata(), 2048, foxglove=SceneOptions(lane_lines=lines)) as w:
        for s in steps:
            w.write_step(*s)
    layout = chunk_layout(path)
    road_end = next(e for _, e, c in layout if "/road" in c)
    blob = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    for offset in sorted({road_end - 1, road_end, *np.linspace(road_end, len(blob) - 1, 6)}):
        offset = int(offset)
        cut.write_bytes(blob[:offset])
        out = tmp_path / "fixed.mcap"
        (report,) = recover(cut, out=out)
        kept_road = int(road_end <= offset)
        scenes = sum(len(c.get("/scene", [])) for _, e, c in layout if e <= offset)
        assert report.kept_messages["/road"] == kept_road, offset
        assert report.kept_messages["/scene"] == scenes, offset
        assert report.lost_messages["/road"] in (None, 1 - kept_road)  # None: summary cut
        decoded = _stock_decoded(out)
        assert set(decoded) == {*TOPICS, "/scene", "/road"}
        assert len(decoded["/road"]) == kept_road and len(decoded["/scene"]) == scenes
        if kept_road:
            assert len(decoded["/road"][0].entities[0].lines) == 3
        data = read_shard(out, topics=TOPICS)
        assert data.summary is not None
        assert data.summary["messages_road"] == data.summary["rows_road"] == str(kept_road)
    # a shard written before /road existed (no /road channel, no summary count) gains none
    scan = salvage(path)
    assert scan.summary is not None
    scan.summary = {k: v for k, v in scan.summary.items() if not k.endswith("_road")}
    scan.chunks = [[m for m in c if m[0] != CHANNEL_IDS["/road"]] for c in scan.chunks]
    scan.channel_topics.discard("/road")
    report, _ = rewrite(scan, tmp_path / "old.mcap")
    assert "/road" not in report.kept_messages and report.kept_messages["/scene"] == len(steps)
    assert set(_stock_decoded(tmp_path / "old.mcap")) == {*TOPICS, "/scene"}


def test_a_foxglove_dataset_verifies_inspects_and_recovers(tmp_path):
    from lcpipe.sim.runner import simulate_dataset

    folder = tmp_path / "fox"
    simulate_dataset(
        make_scenario(*TINY, "run.duration_s=5"), folder, shards=1, workers=1, foxglove=True
    )
    assert verify_dataset(folder) == []
    info = dataset_info(folder)
    assert info["steps"] == load_manifest(folder).shards[0].steps
    entry = load_manifest(folder).shards[0]
    assert set(entry.messages) == set(TOPICS)  # the manifest counts the step topics only
    shard = folder / entry.file
    blob = shard.read_bytes()
    shard.write_bytes(blob[: len(blob) - 200])  # summary section and footer lost
    assert verify_dataset(folder)
    (report,) = recover(folder)
    assert report.kept_messages["/road"] == 1 and report.kept_messages["/scene"] == entry.steps
    assert verify_dataset(folder) == []
    decoded = _stock_decoded(shard)
    assert len(decoded["/road"]) == 1 and len(decoded["/scene"]) == entry.steps
