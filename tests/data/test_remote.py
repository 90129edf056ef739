"""push / pull / resolve_dataset through a shared folder and a real S3-compatible server.

The object store is moto's server (``moto[server]``, a test dependency) started on a free
localhost port; lcpipe talks to it with ``pyarrow.fs.S3FileSystem`` over HTTP, pointed there by
the standard ``AWS_ENDPOINT_URL`` variable — no client is patched.
"""

from __future__ import annotations

import socket

import pytest

from lcpipe.data import load_manifest, verify_dataset
from lcpipe.data.remote import locate, pull, push, resolve_dataset
from lcpipe.errors import DatasetError

from . import tiny

moto_server = pytest.importorskip("moto.server")
pafs = pytest.importorskip("pyarrow.fs")

BUCKET = "team-data"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3():
    """A local S3-compatible server with one bucket; the AWS variables point at it."""
    port = _free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{port}")
        mp.setenv("AWS_ACCESS_KEY_ID", "testing")
        mp.setenv("AWS_SECRET_ACCESS_KEY", "testing")
        mp.setenv("AWS_REGION", "us-east-1")
        mp.delenv("AWS_ENDPOINT_URL_S3", raising=False)
        fs = pafs.S3FileSystem(
            endpoint_override=f"127.0.0.1:{port}", scheme="http", region="us-east-1",
            access_key="testing", secret_key="testing", allow_bucket_creation=True,
        )  # fmt: skip
        fs.create_dir(BUCKET)
        yield fs
    server.stop()


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    base = tmp_path_factory.mktemp("remote")
    return tiny.simulate(base / "a", seed=0), tiny.simulate(base / "b", seed=1, shards=1)


def _same_files(a, b):
    ma = load_manifest(a)
    assert load_manifest(b).dataset_id == ma.dataset_id
    for s in ma.shards:
        assert (a / s.file).read_bytes() == (b / s.file).read_bytes()
    assert (a / "manifest.json").read_bytes() == (b / "manifest.json").read_bytes()


def test_push_pull_through_s3(s3, datasets, tmp_path):
    a, b = datasets
    url = f"s3://{BUCKET}/datasets/a"
    r = push(a, url)
    assert len(r.transferred) == 2 and not r.skipped and not r.up_to_date
    listed = {
        i.path for i in s3.get_file_info(pafs.FileSelector(f"{BUCKET}/datasets/a", recursive=True))
    }
    assert f"{BUCKET}/datasets/a/manifest.json" in listed
    assert push(a, url).up_to_date
    with pytest.raises(DatasetError, match=r"holds another dataset.*immutable"):
        push(b, url)
    got = pull(url, tmp_path / "copy")
    assert len(got.transferred) == 2
    _same_files(a, tmp_path / "copy")
    assert verify_dataset(tmp_path / "copy") == []
    again = pull(url, tmp_path / "copy")  # resuming into the same dataset: nothing to fetch
    assert again.transferred == [] and len(again.skipped) == 2
    # an interrupted pull (no manifest yet, a shard half there) is resumed
    (tmp_path / "copy" / "manifest.json").unlink()
    half = tmp_path / "copy" / "shards" / "shard_00001.mcap"
    half.write_bytes(half.read_bytes()[:1000])
    resumed = pull(url, tmp_path / "copy")
    assert resumed.transferred == ["shards/shard_00001.mcap"]
    _same_files(a, tmp_path / "copy")
    with pytest.raises(DatasetError, match="already holds dataset"):
        pull(f"s3://{BUCKET}/datasets/a", tiny.copy(b, tmp_path / "b"))


def test_pull_checks_every_hash(s3, datasets, tmp_path):
    a, _ = datasets
    url = f"s3://{BUCKET}/datasets/damaged"
    push(a, url)
    key = f"{BUCKET}/datasets/damaged/shards/shard_00001.mcap"
    with s3.open_input_stream(key) as f:
        blob = bytearray(f.read())
    blob[len(blob) // 2] ^= 0x01
    with s3.open_output_stream(key) as f:
        f.write(bytes(blob))
    with pytest.raises(DatasetError, match=r"shard_00001\.mcap: sha256 .* damaged"):
        pull(url, tmp_path / "copy")
    assert not (tmp_path / "copy" / "manifest.json").exists()
    assert not list((tmp_path / "copy").rglob("*.part"))


def test_a_half_pushed_dataset_is_not_a_dataset(s3, datasets, tmp_path):
    a, _ = datasets
    bad = tiny.copy(a, tmp_path / "a")
    blob = bytearray((bad / "shards" / "shard_00001.mcap").read_bytes())
    blob[-100] ^= 0x01
    (bad / "shards" / "shard_00001.mcap").write_bytes(bytes(blob))
    url = f"s3://{BUCKET}/datasets/half"
    with pytest.raises(DatasetError, match="does not match its manifest"):
        push(bad, url)
    assert s3.get_file_info(f"{BUCKET}/datasets/half/shards/shard_00000.mcap").size > 0
    with pytest.raises(DatasetError, match=r"no manifest there.*push that has not finished"):
        pull(url, tmp_path / "copy")
    with pytest.raises(DatasetError, match="no manifest there"):
        resolve_dataset(url, cache_dir=tmp_path / "cache")
    # pushing the repaired dataset completes it, skipping the shard already there
    done = push(a, url)
    assert done.skipped == ["shards/shard_00000.mcap"]
    _same_files(a, pull(url, tmp_path / "copy").folder)


def test_resolve_dataset_caches_by_id(s3, datasets, tmp_path):
    a, _ = datasets
    url = f"s3://{BUCKET}/datasets/cached"
    push(a, url)
    cache = tmp_path / "cache"
    local = resolve_dataset(url, cache_dir=cache)
    assert local == cache / load_manifest(a).dataset_id
    _same_files(a, local)
    stamp = (local / "manifest.json").stat().st_mtime_ns
    assert resolve_dataset(url, cache_dir=cache) == local
    assert (local / "manifest.json").stat().st_mtime_ns == stamp
    assert [p.name for p in cache.iterdir()] == [local.name]  # no leftovers
    assert resolve_dataset(a) == a and resolve_dataset(f"file://{a}") == a


def test_shared_folder(datasets, tmp_path):
    a, _ = datasets
    shared = tmp_path / "team" / "a"
    push(a, str(shared))
    assert verify_dataset(shared) == []
    assert not list(shared.rglob("*.part"))
    _same_files(a, pull(f"file://{shared}", tmp_path / "mine").folder)
    with pytest.raises(DatasetError, match="unsupported URL scheme"):
        locate("gs://bucket/x")
    with pytest.raises(DatasetError, match="no manifest there"):
        pull(str(tmp_path / "nothing"), tmp_path / "x")
