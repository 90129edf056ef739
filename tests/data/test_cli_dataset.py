"""``lcpipe dataset …`` through Typer's CliRunner: every command, and one-line errors."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from lcpipe.cli_dataset import dataset_app
from lcpipe.data import load_manifest

from . import tiny

app = typer.Typer()
app.add_typer(dataset_app, name="dataset")


def run(*args: str):
    return CliRunner().invoke(app, ["dataset", *map(str, args)])


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return tiny.simulate(tmp_path_factory.mktemp("cli") / "ds")


def test_info(ds, tmp_path):
    r = run("info", ds)
    assert r.exit_code == 0, r.output
    for text in ("dataset id", "lane changes completed", "distinct", "episodes", "run.worlds"):
        assert text in r.output
    r = run("info", ds, "--json")
    info = json.loads(r.output)
    m = load_manifest(ds)
    assert info["dataset_id"] == m.dataset_id and info["steps"] == m.totals()["steps"]
    assert info["lane_changes"]["completed"] == sum(
        s.stats["lane_changes"]["completed"] for s in m.shards
    )
    assert info["vehicles"] > 0 and info["format_version"] == 1
    other = tiny.simulate(tmp_path / "other", "road.n_lanes=4", shards=1)
    r = run("info", ds, "--diff", other)
    assert r.exit_code == 0 and "config.road.n_lanes" in r.output
    d = json.loads(run("info", ds, "--diff", other, "--json").output)
    assert ["road.n_lanes", 3, 4] in d["config"]


def test_verify_and_recover(ds, tmp_path):
    r = run("verify", ds)
    assert r.exit_code == 0 and r.output.startswith("OK:") and "2 shard(s)" in r.output
    bad = tiny.copy(ds, tmp_path / "bad")
    shard = bad / "shards" / "shard_00000.mcap"
    blob = bytearray(shard.read_bytes())
    blob[len(blob) // 3] ^= 0x08  # one bit in the traffic chunk
    shard.write_bytes(bytes(blob))
    r = run("verify", bad)
    assert r.exit_code == 1 and "sha256" in r.output and "CRC" in r.output
    assert "Traceback" not in r.output
    r = run("recover", bad)
    assert r.exit_code == 0 and "rewritten" in r.output and "lost" in r.output
    assert run("verify", bad).exit_code == 0
    assert "nothing to recover" in run("recover", bad).output


def test_merge_split_export(ds, tmp_path):
    r = run("merge", ds, ds, "--out", tmp_path / "m")
    assert r.exit_code == 0 and "skipped" in r.output and "2 shard(s)" in r.output
    r = run("split", ds, "--eval-fraction", "0.5")
    assert r.exit_code == 1 and "immutable" in r.output
    r = run("split", ds, "--eval-fraction", "0.5", "--out", tmp_path / "s")
    assert r.exit_code == 0 and "version 2" in r.output
    r = run("export", ds, "--format", "parquet", "--out", tmp_path / "pq")
    assert r.exit_code == 0 and (tmp_path / "pq" / "episodes.parquet").exists()
    assert run("export", ds, "--format", "csv", "--out", tmp_path / "x").exit_code == 1


def test_push_pull(ds, tmp_path):
    r = run("push", ds, f"file://{tmp_path / 'shared'}")
    assert r.exit_code == 0 and "pushed 2 shard(s)" in r.output
    r = run("pull", tmp_path / "shared", tmp_path / "mine")
    assert r.exit_code == 0 and "sha256 checked" in r.output
    assert load_manifest(tmp_path / "mine").dataset_id == load_manifest(ds).dataset_id


def _bad_inputs(ds, tmp_path):
    missing = tmp_path / "missing"
    empty = tmp_path / "empty"
    empty.mkdir()
    corrupt = tiny.copy(ds, tmp_path / "corrupt")
    (corrupt / "manifest.json").write_text('{"format_version": 1, "name": ')
    future = tiny.copy(ds, tmp_path / "future")
    data = json.loads((future / "manifest.json").read_text())
    (future / "manifest.json").write_text(json.dumps(data | {"format_version": 9}))
    shard = ds / "shards" / "shard_00000.mcap"
    return [
        (missing, "no such folder"),
        (empty, "not a dataset"),
        (corrupt / "manifest.json", "not valid JSON"),
        (future / "manifest.json", "format_version 9"),
        (shard, "not a dataset"),
    ]


COMMANDS = [
    ("info", "{}"),
    ("info", "{} --json"),
    ("verify", "{}"),
    ("merge", "{} --out {out}"),
    ("split", "{} --eval-fraction 0.2 --out {out}"),
    ("export", "{} --out {out}"),
    ("push", "{} {out}"),
    ("pull", "{} {out}"),
]


@pytest.mark.parametrize(("command", "args"), COMMANDS)
def test_bad_inputs_give_one_line_errors(ds, tmp_path, command, args):
    for i, (target, message) in enumerate(_bad_inputs(ds, tmp_path)):
        out = tmp_path / f"out{i}"
        folder = target.parent if target.name == "manifest.json" else target
        argv = args.format(folder, out=out).split()
        r = run(command, *argv)
        assert r.exit_code == 1, (command, target, r.output)
        assert "Traceback" not in r.output and isinstance(r.exception, SystemExit)
        lines = [line for line in r.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), r.output
        if command != "pull":
            assert message in lines[0] and str(folder) in lines[0], (command, lines[0])
        else:
            assert str(folder) in lines[0], lines[0]


def test_recover_bad_inputs(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 64)
    for target, message in ((tmp_path / "nope", "no such"), (junk, "not an MCAP file")):
        r = run("recover", target)
        assert r.exit_code == 1 and r.output.startswith("error:") and message in r.output
        assert str(target) in r.output and len(r.output.strip().splitlines()) == 1
