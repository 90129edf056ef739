"""merge and split: new dataset versions, deterministic, splits and provenance kept."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lcpipe.config import RewardConfig
from lcpipe.data import load_manifest, read_shard, verify_dataset
from lcpipe.data.inspect import dataset_info, diff_info
from lcpipe.data.merge import merge_datasets, split_counts, split_dataset
from lcpipe.data.transitions import load_transitions
from lcpipe.errors import DatasetError

from . import tiny


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    base = tmp_path_factory.mktemp("merge")
    a = tiny.simulate(base / "a", seed=0)
    b = tiny.simulate(base / "b", seed=1)
    dense = tiny.simulate(base / "dense", "lane_change.command_rate_per_s=0.2", seed=2, shards=1)
    return a, b, dense


def _eval_episodes(folder):
    """(source dataset id, original shard index, episode id) of every eval transition."""
    data, _ = load_transitions([folder], "extended", RewardConfig())
    manifest = load_manifest(folder)
    by_index = {s.shard_index: s for s in manifest.shards}
    out = set()
    for uid in np.unique(data["eval"]["episode_id"]).tolist():
        entry = by_index[(uid >> 32) & 0xFFFFFF]
        origin = entry.source or {
            "dataset_id": manifest.dataset_id,
            "shard_index": entry.shard_index,
        }
        out.add((origin["dataset_id"], origin["shard_index"], uid & 0xFFFFFFFF))
    return out


def test_merge_renumbers_keeps_splits_and_counts_duplicates_once(sources, tmp_path):
    a, b, _ = sources
    report = merge_datasets([a, b, a], tmp_path / "ab")
    m = report.manifest
    assert report.shards_taken == 4 and len(report.duplicates) == 2
    assert [s.shard_index for s in m.shards] == [0, 1, 2, 3]
    assert [s.file for s in m.shards] == [f"shards/shard_{k:05d}.mcap" for k in range(4)]
    ma, mb = load_manifest(a), load_manifest(b)
    assert [s.split_key for s in m.shards] == [0, 1, 0, 1]
    assert [s.split_index for s in m.shards] == [None, None, 0, 1]
    assert [s.source["dataset_id"] for s in m.shards] == [ma.dataset_id] * 2 + [mb.dataset_id] * 2
    assert [s.sha256 for s in m.shards] == [s.sha256 for s in (*ma.shards, *mb.shards)]
    assert m.configs == {} and all(s.config_hash is None for s in m.shards)
    assert [d["dataset_id"] for d in m.derived_from] == [
        ma.dataset_id,
        mb.dataset_id,
        ma.dataset_id,
    ]
    assert m.seeds == [0, 1] and m.totals()["steps"] == ma.totals()["steps"] * 2
    assert verify_dataset(tmp_path / "ab") == []
    # the split of every episode is the one it had in its source
    assert _eval_episodes(tmp_path / "ab") == _eval_episodes(a) | _eval_episodes(b)
    # deterministic
    again = merge_datasets([a, b, a], tmp_path / "ab2").manifest
    assert again.dataset_id == m.dataset_id
    strip = lambda man: dataclasses.replace(man, created="", name="")  # noqa: E731
    assert strip(again).to_json() == strip(m).to_json()
    # a merge of merges keeps the original provenance and split index
    nested = merge_datasets([b, tmp_path / "ab"], tmp_path / "nested").manifest
    assert [s.split_key for s in nested.shards] == [0, 1, 0, 1]
    assert nested.shards[2].source["dataset_id"] == ma.dataset_id


def test_merge_of_different_configs_records_each(sources, tmp_path):
    a, _, dense = sources
    m = merge_datasets([a, dense], tmp_path / "mixed").manifest
    ma, md = load_manifest(a), load_manifest(dense)
    assert set(m.configs) == {ma.config_hash, md.config_hash}
    assert [s.config_hash for s in m.shards] == [ma.config_hash] * 2 + [md.config_hash]
    assert m.config_hash == ma.config_hash
    for s in m.shards:
        shard = read_shard(tmp_path / "mixed" / s.file, ())
        assert shard.metadata["config_hash"] == m.shard_config_hash(s)
    assert verify_dataset(tmp_path / "mixed") == []
    info = dataset_info(tmp_path / "mixed", read_shards=False)
    assert [c["shards"] for c in info["configs"]] == [2, 1]
    assert info["configs"][1]["differs_from_first"] == {"lane_change.command_rate_per_s": 0.2}
    diff = diff_info(a, dense)
    assert diff["config"] == [["lane_change.command_rate_per_s", 0.1, 0.2]]


def test_merge_refusals(sources, tmp_path):
    a, b, _ = sources
    split = split_dataset(b, 0.3, tmp_path / "b30").out
    with pytest.raises(DatasetError, match=r"different eval fractions.*--eval-fraction"):
        merge_datasets([a, split], tmp_path / "x")
    m = merge_datasets([a, split], tmp_path / "x", eval_fraction=0.3).manifest
    assert m.eval_fraction == 0.3
    with pytest.raises(DatasetError, match="immutable"):
        merge_datasets([a, b], a)
    with pytest.raises(DatasetError, match="already exists"):
        merge_datasets([a, b], tmp_path / "x")
    with pytest.raises(DatasetError, match="no such folder"):
        merge_datasets([a, tmp_path / "nowhere"], tmp_path / "y")


def test_split_writes_a_new_version(sources, tmp_path):
    a = tiny.copy(sources[0], tmp_path / "a")
    before = (a / "manifest.json").read_bytes()
    with pytest.raises(DatasetError, match=r"immutable.*--out"):
        split_dataset(a, 0.5, None)
    r = split_dataset(a, 0.5, tmp_path / "a50")
    m, source = r.manifest, load_manifest(a)
    assert (a / "manifest.json").read_bytes() == before
    assert m.eval_fraction == 0.5 and m.version == "2" and m.split_rule == source.split_rule
    assert (
        m.dataset_id != source.dataset_id and m.derived_from[0]["dataset_id"] == source.dataset_id
    )
    assert [s.sha256 for s in m.shards] == [s.sha256 for s in source.shards]
    assert verify_dataset(tmp_path / "a50") == []
    assert r.episodes == split_counts(m) and sum(r.episodes.values()) == source.totals()["episodes"]
    assert 0.3 < r.episodes["eval"] / sum(r.episodes.values()) < 0.7
    # the loader follows the new split; the same split again gives the same id
    _, report = load_transitions([tmp_path / "a50"], "extended", RewardConfig())
    assert report.episodes["eval"] == r.episodes["eval"]
    assert split_dataset(a, 0.5, tmp_path / "again").manifest.dataset_id == m.dataset_id
    back = split_dataset(tmp_path / "a50", 0.1, tmp_path / "back").manifest
    assert back.dataset_id == source.dataset_id and back.version == "3"
