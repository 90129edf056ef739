"""Datasets: manifest contents, refusals, concurrent shard adds, verification, stable split."""

from __future__ import annotations

import json
import multiprocessing
import shutil

import numpy as np
import pytest

from lcpipe.data import (
    FORMAT_VERSION,
    TOPICS,
    add_shard,
    create_dataset,
    is_eval_episode,
    load_manifest,
    verify_dataset,
)
from lcpipe.data.dataset import sha256_file
from lcpipe.errors import DataFormatError, DatasetError

from .conftest import CONFIG_HASH, CONFIG_JSON, make_steps, write_steps


def _dataset(tmp_path, name="ds"):
    create_dataset(tmp_path / name, name, CONFIG_JSON, "pd+noise")
    return tmp_path / name


def _shard(folder, k, n_steps=8):
    return write_steps(folder / "shards" / f"shard_{k:05d}.mcap", make_steps(n_steps, seed=k),
                       chunk_size=4096, seed=7, shard_index=k)  # fmt: skip


def test_create_and_add_shards(tmp_path):
    folder = _dataset(tmp_path)
    manifest = load_manifest(folder)
    assert manifest.format_version == FORMAT_VERSION and manifest.shards == []
    assert manifest.config == json.loads(CONFIG_JSON) and manifest.config_hash == CONFIG_HASH
    assert manifest.behaviour_policy == "pd+noise" and manifest.created.endswith("+00:00")
    entry = add_shard(folder, _shard(folder, 0), seed=7, shard_index=0, counts={"lane_changes": 3})
    assert entry.file == "shards/shard_00000.mcap"
    assert entry.sha256 == sha256_file(folder / entry.file)
    assert entry.size_bytes == (folder / entry.file).stat().st_size
    assert entry.steps == 8 and entry.messages == dict.fromkeys(TOPICS, 8)
    assert entry.stats == {"lane_changes": 3}
    add_shard(folder, _shard(folder, 1), seed=7, shard_index=1)
    manifest = load_manifest(folder)
    assert [s.shard_index for s in manifest.shards] == [0, 1] and manifest.seeds == [7]
    assert manifest.totals()["steps"] == 16
    assert verify_dataset(folder) == []
    # re-adding the same file replaces its entry; a shard copied from elsewhere is copied in
    add_shard(folder, folder / entry.file, seed=7, shard_index=0)
    outside = write_steps(tmp_path / "elsewhere.mcap", make_steps(5), seed=7, shard_index=2)
    add_shard(folder, outside, seed=7, shard_index=2)
    assert (folder / "shards" / "elsewhere.mcap").exists()
    assert len(load_manifest(folder).shards) == 3
    assert verify_dataset(folder) == []


def test_dataset_id_is_a_content_hash(tmp_path):
    a, b = _dataset(tmp_path, "a"), _dataset(tmp_path, "b")
    for folder in (a, b):
        for k in (0, 1):
            add_shard(folder, _shard(folder, k), seed=7, shard_index=k)
    assert load_manifest(a).dataset_id == load_manifest(b).dataset_id
    assert load_manifest(a).dataset_id != load_manifest(_dataset(tmp_path, "c")).dataset_id


def test_create_refuses_existing_datasets(tmp_path):
    folder = _dataset(tmp_path)
    add_shard(folder, _shard(folder, 0), seed=7, shard_index=0)
    with pytest.raises(DatasetError, match="already exists"):
        create_dataset(folder, "ds", CONFIG_JSON, "pd")
    create_dataset(folder, "ds", CONFIG_JSON, "pd", overwrite=True)
    assert load_manifest(folder).shards == [] and not list((folder / "shards").iterdir())
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(DatasetError, match="not a dataset"):
        create_dataset(other, "x", CONFIG_JSON, "pd", overwrite=True)
    assert (other / "thesis.tex").exists()


def test_add_shard_refusals(tmp_path):
    folder = _dataset(tmp_path)
    with pytest.raises(DatasetError, match="not a dataset"):
        add_shard(tmp_path / "nowhere", _shard(folder, 0), seed=7, shard_index=0)
    other = write_steps(tmp_path / "other.mcap", make_steps(3), seed=7, shard_index=0)
    meta_other = tmp_path / "other-config.mcap"
    from lcpipe.data import ShardWriter

    with ShardWriter(meta_other, {"config_hash": "abc"}) as w:
        w.write_step(0, 0.0, {}, {}, {})
    with pytest.raises(DatasetError, match="another config"):
        add_shard(folder, meta_other, seed=7, shard_index=5)
    add_shard(folder, other, seed=7, shard_index=0)
    with pytest.raises(DatasetError, match="shard index 0"):
        add_shard(folder, _shard(folder, 3), seed=7, shard_index=0)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(_shard(folder, 4).read_bytes()[:-100])
    with pytest.raises(DatasetError, match="incomplete"):
        add_shard(folder, cut, seed=7, shard_index=4)


def _add_many(args):
    folder, paths = args
    for k, path in paths:
        add_shard(folder, path, seed=7, shard_index=k)


def test_concurrent_add_shard_keeps_every_shard(tmp_path):
    folder = _dataset(tmp_path)
    paths = [(k, _shard(folder, k, n_steps=2)) for k in range(12)]
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(3) as pool:
        pool.map(_add_many, [(folder, paths[i::3]) for i in range(3)])
    manifest = load_manifest(folder)
    assert [s.shard_index for s in manifest.shards] == list(range(12))
    assert verify_dataset(folder) == []
    assert not list(folder.glob(".manifest.*.tmp"))


def test_load_manifest_refuses_unknown_versions_and_edits(tmp_path):
    folder = _dataset(tmp_path)
    add_shard(folder, _shard(folder, 0), seed=7, shard_index=0)
    file = folder / "manifest.json"
    data = json.loads(file.read_text())
    file.write_text(json.dumps(data | {"format_version": 99}))
    with pytest.raises(DataFormatError, match=r"manifest\.json.*format_version 99.*upgrade lcpipe"):
        load_manifest(folder)
    assert "upgrade lcpipe" in verify_dataset(folder)[0]
    file.write_text(json.dumps(data | {"dataset_id": "0" * 64}))
    with pytest.raises(DataFormatError, match="dataset_id"):
        load_manifest(file)
    file.write_text("{not json")
    with pytest.raises(DataFormatError, match="not valid JSON"):
        load_manifest(folder)
    del data["shards"][0]["sha256"]
    file.write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match=r"shards\[0\]\.sha256"):
        load_manifest(folder)


def test_verify_finds_problems(tmp_path):
    folder = _dataset(tmp_path)
    for k in range(3):
        add_shard(folder, _shard(folder, k, n_steps=20), seed=7, shard_index=k)
    assert verify_dataset(folder) == []
    shards = folder / "shards"
    # a flipped byte inside a chunk: hash mismatch and a CRC failure
    blob = bytearray((shards / "shard_00000.mcap").read_bytes())
    blob[len(blob) // 3] ^= 0xFF
    (shards / "shard_00000.mcap").write_bytes(bytes(blob))
    # a truncated shard; a missing shard; an unlisted one
    blob = (shards / "shard_00001.mcap").read_bytes()
    (shards / "shard_00001.mcap").write_bytes(blob[: len(blob) // 2])
    shutil.move(shards / "shard_00002.mcap", tmp_path / "away.mcap")
    shutil.copy(tmp_path / "away.mcap", shards / "stray.mcap")
    problems = "\n".join(verify_dataset(folder))
    assert "shard_00000.mcap: sha256" in problems
    assert "shard_00001.mcap: size" in problems and "no valid footer" in problems
    assert "shard_00002.mcap: missing" in problems
    assert "stray.mcap: not listed" in problems


def test_split_is_stable_and_about_the_fraction():
    ids = np.arange(1, 20001, dtype=np.uint64)
    mask = is_eval_episode(3, ids, 0.1)
    assert mask.dtype == bool and abs(mask.mean() - 0.1) < 0.01
    assert np.array_equal(mask, is_eval_episode(3, ids, 0.1))
    assert not np.array_equal(mask, is_eval_episode(4, ids, 0.1))
    assert is_eval_episode(3, 17, 0.1)[0] == mask[16]
    assert not is_eval_episode(3, ids, 0.0).any() and is_eval_episode(3, ids, 1.0).all()
    # pinned values: the rule must never change within a format version
    assert np.flatnonzero(is_eval_episode(0, ids[:100], 0.1)).tolist() == PINNED_EVAL_IDS


PINNED_EVAL_IDS = [0, 17, 24, 26, 42, 46, 57, 72, 74]  # indices into ids 1..100
