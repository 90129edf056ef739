"""export: Parquet tables that hold exactly the shards' values."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from lcpipe.data import TOPICS, load_manifest, read_shard
from lcpipe.data.episodes import EPISODE_COLUMNS, episode_table
from lcpipe.data.export import export_parquet
from lcpipe.errors import DatasetError

from . import tiny


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    base = tmp_path_factory.mktemp("export")
    folder = tiny.simulate(base / "ds")
    record = export_parquet(folder, base / "out")
    return folder, base / "out", record


def test_tables_round_trip_the_shards(exported):
    folder, out, record = exported
    manifest = load_manifest(folder)
    for topic in TOPICS:
        table = pq.read_table(out / f"{topic.strip('/')}.parquet")
        assert pq.ParquetFile(out / f"{topic.strip('/')}.parquet").num_row_groups == 2
        assert table.schema.metadata[b"lcpipe.dataset_id"] == manifest.dataset_id.encode()
        assert table.schema.field("speed_mps" if topic != "/events" else "kind").metadata[b"doc"]
        shard_col = table.column("shard").to_numpy()
        for s in manifest.shards:
            want = read_shard(folder / s.file, (topic,)).columns[topic]
            rows = shard_col == s.shard_index
            for name, values in want.items():
                got = table.column(name).to_numpy()[rows]
                assert got.dtype == values.dtype, (topic, name)
                assert np.array_equal(got, values), (topic, name)
            if topic == "/agents":
                is_eval = table.column("is_eval").to_numpy()[rows]
                assert np.array_equal(is_eval, manifest.is_eval_entry(s, want["episode_id"]))
        assert record["tables"][topic.strip("/")]["rows"] == table.num_rows
        assert table.num_rows == manifest.totals()["rows"][topic]
    events = pq.read_table(out / "events.parquet").to_pydict()
    assert all(n == {1: "ENTERED", 2: "LEFT"}.get(k, n) for k, n in
               zip(events["kind"], events["kind_name"], strict=True))  # fmt: skip
    assert json.loads((out / "export.json").read_text()) == record


def test_episodes_table(exported):
    folder, out, _ = exported
    manifest = load_manifest(folder)
    table = pq.read_table(out / "episodes.parquet")
    assert table.column_names == [*EPISODE_COLUMNS, "shard", "is_eval"]
    assert table.num_rows == manifest.totals()["episodes"]
    cols = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}
    for s in manifest.shards:
        rows = cols["shard"] == s.shard_index
        agents = read_shard(folder / s.file).columns["/agents"]
        want = episode_table(agents)
        for name in EPISODE_COLUMNS:
            assert np.array_equal(cols[name][rows], want[name]), name
        # returns are the sums of the logged reward components
        for eid, ret in zip(cols["episode_id"][rows][:5], cols["R"][rows][:5], strict=True):
            mine = agents["episode_id"] == eid
            total = (agents["r_acce"] + agents["r_rate"] + agents["r_time"])[mine].sum()
            assert ret == pytest.approx(total)
        lc = cols["kind"][rows] == 0
        outcomes = dict(zip(*np.unique(cols["outcome"][rows][lc], return_counts=True), strict=True))
        for name, n in s.stats["lane_changes"].items():
            assert outcomes.get(name, 0) == n, name  # the simulator's own counts
    assert not cols["partial"].any()


def test_export_refusals(exported, tmp_path):
    folder, out, _ = exported
    with pytest.raises(DatasetError, match="already exists"):
        export_parquet(folder, out)
    with pytest.raises(DatasetError, match="unknown table"):
        export_parquet(folder, tmp_path / "x", tables=["vehicles"])
    only = export_parquet(folder, tmp_path / "ep", tables=["episodes"])
    assert (
        list(only["tables"]) == ["episodes"] and not (tmp_path / "ep" / "agents.parquet").exists()
    )


def test_readme_documents_the_episode_table():
    from pathlib import Path

    from lcpipe.data.export import episodes_markdown

    readme = Path(__file__).resolve().parents[2] / "datasets" / "README.md"
    assert episodes_markdown() in readme.read_text(), (
        "datasets/README.md is out of date: paste lcpipe.data.export.episodes_markdown() into "
        "its Parquet export section"
    )
