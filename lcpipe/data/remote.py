"""Datasets kept where a team keeps data: a shared folder or an S3-compatible object store.

URLs
    ``/shared/datasets/paper`` or ``file:///shared/datasets/paper`` (a folder: NFS, SMB, a
    mounted drive) and ``s3://bucket/prefix/paper`` (AWS S3, MinIO, Ceph, R2, …). The remote
    layout is the local one: ``<url>/manifest.json`` and ``<url>/shards/*.mcap``.

S3 access goes through ``pyarrow.fs.S3FileSystem``: pyarrow is already a dependency (no new one,
where ``s3fs`` would bring aiobotocore/botocore and their pins), it streams multipart uploads and
downloads in C++, and its filesystem interface serves local folders too, so one code path handles
both. Credentials come from the usual AWS chain (``AWS_ACCESS_KEY_ID``/``AWS_SECRET_ACCESS_KEY``,
``~/.aws/credentials``, instance roles); another S3-compatible server is named by the standard
``AWS_ENDPOINT_URL_S3`` or ``AWS_ENDPOINT_URL`` variables (``http://host:port``) or by the URL query
``s3://bucket/path?endpoint_override=host:port&scheme=http``; the region by ``AWS_REGION`` /
``AWS_DEFAULT_REGION`` (else looked up from the bucket on AWS).

Push uploads every shard listed in the manifest, checking each one's sha256 as it streams, and the
manifest **last**: a dataset without its manifest is not a dataset, so a reader never sees a
half-pushed one as complete. A destination that already holds the same dataset id is left alone;
one holding another dataset is refused (published versions are immutable). An interrupted push
is resumed by pushing again (shards already there with the right size are skipped; a pull checks
their hashes anyway).

Pull downloads the manifest, then every shard to ``<name>.part``, checks its sha256 against the
manifest and renames it; the manifest is written last. :func:`resolve_dataset` turns a path or URL
into a local folder for the trainer and the evaluator, pulling a URL into a cache keyed by the
dataset id (``$LCPIPE_CACHE_DIR``, else ``$XDG_CACHE_HOME/lcpipe/datasets``, else
``~/.cache/lcpipe/datasets``): ids are content hashes, so a cached copy never goes stale.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow.fs as pafs

from lcpipe.errors import DataFormatError, DatasetError

from .dataset import MANIFEST_NAME, SHARDS_DIR, Manifest, load_manifest, parse_manifest, sha256_file

BLOCK = 8 << 20
#: progress callback: (shard file, bytes transferred so far)
Progress = Callable[[str, int], None]


def is_url(text: str | os.PathLike[str]) -> bool:
    """Whether ``text`` is a URL (``scheme://…``) rather than a local path."""
    return "://" in str(text)


@dataclasses.dataclass(frozen=True)
class Location:
    """A dataset folder on some filesystem."""

    url: str  # as the user gave it, for messages
    fs: pafs.FileSystem
    root: str  # the folder's path on ``fs``
    local: bool

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}" if self.root else rel

    def name(self, rel: str) -> str:
        """A remote file as the user would name it."""
        return f"{self.url.split('?')[0].rstrip('/')}/{rel}"


def _s3(url: str) -> Location:
    parsed = urllib.parse.urlsplit(url)
    bucket = parsed.netloc
    if not bucket:
        raise DatasetError(f"{url}: no bucket in the URL (expected s3://bucket/path)")
    query = {k: v[-1] for k, v in urllib.parse.parse_qs(parsed.query).items()}
    unknown = set(query) - {"endpoint_override", "scheme", "region"}
    if unknown:
        raise DatasetError(f"{url}: unknown URL parameter(s) {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    endpoint = query.get("endpoint_override")
    scheme = query.get("scheme")
    if endpoint is None:
        env = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
        if env:
            split = urllib.parse.urlsplit(env if "://" in env else f"https://{env}")
            endpoint, scheme = split.netloc, scheme or split.scheme
    if endpoint:
        kwargs["endpoint_override"] = endpoint
        kwargs["scheme"] = scheme or "https"
    region = (
        query.get("region") or os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION")
    )
    if region is None and not endpoint:
        with contextlib.suppress(OSError):
            region = pafs.resolve_s3_region(bucket)
    kwargs["region"] = region or "us-east-1"
    try:
        fs = pafs.S3FileSystem(**kwargs)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{url}: cannot open the object store ({exc})") from None
    root = f"{bucket}/{parsed.path.strip('/')}".rstrip("/")
    return Location(url, fs, root, local=False)


def locate(url: str | os.PathLike[str]) -> Location:
    """The filesystem and folder of a path, ``file://`` or ``s3://`` URL."""
    text = str(url)
    if text.startswith("s3://"):
        return _s3(text)
    if text.startswith("file://"):
        parsed = urllib.parse.urlsplit(text)
        if parsed.netloc not in ("", "localhost"):
            raise DatasetError(f"{text}: file:// URLs name a local path (file:///path)")
        text = urllib.parse.unquote(parsed.path)
    elif is_url(text):
        scheme = text.split("://", 1)[0]
        raise DatasetError(
            f"{text}: unsupported URL scheme {scheme!r} (use a path, file:// or s3://)"
        )
    return Location(str(url), pafs.LocalFileSystem(), str(Path(text).absolute()), local=True)


def _exists(loc: Location, rel: str) -> pafs.FileInfo | None:
    try:
        info = loc.fs.get_file_info(loc.path(rel))
    except OSError as exc:
        raise DatasetError(f"{loc.name(rel)}: cannot reach it ({_short(exc)})") from None
    return None if info.type == pafs.FileType.NotFound else info


def _short(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]


def read_remote_manifest(loc: Location) -> tuple[Manifest, bytes]:
    """The manifest at ``loc`` and its exact bytes; a clear error if there is none."""
    where = loc.name(MANIFEST_NAME)
    if _exists(loc, MANIFEST_NAME) is None:
        raise DatasetError(
            f"{where}: no manifest there: not a dataset, or a push that has not finished"
        )
    try:
        with loc.fs.open_input_stream(loc.path(MANIFEST_NAME)) as f:
            raw = f.read()
    except OSError as exc:
        raise DatasetError(f"{where}: cannot read it ({_short(exc)})") from None
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataFormatError(f"{where}: not valid JSON ({exc})") from None
    return parse_manifest(data, where), raw


# -----------------------------------------------------------------------------------------------
# Push
# -----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class TransferReport:
    """What a push or pull moved."""

    url: str
    folder: Path
    manifest: Manifest
    transferred: list[str]  # shard files moved
    skipped: list[str]  # already there
    bytes: int
    up_to_date: bool = False


def _copy_hashed(src: Any, out: Any, rel: str, progress: Progress | None) -> tuple[str, int]:
    """Copy stream ``src`` to ``out`` block by block: (sha256 of what was copied, its size)."""
    h = hashlib.sha256()
    done = 0
    while block := src.read(BLOCK):
        h.update(block)
        out.write(block)
        done += len(block)
        if progress is not None:
            progress(rel, done)
    return h.hexdigest(), done


def _upload(src: Path, loc: Location, rel: str, sha256: str, progress: Progress | None) -> int:
    """Stream ``src`` to ``rel`` at ``loc``, hashing on the way; a mismatch removes the upload."""
    final = loc.path(rel)
    target = final + ".part" if loc.local else final  # an S3 object appears whole on close
    if loc.local:
        loc.fs.create_dir(final.rsplit("/", 1)[0], recursive=True)
    try:
        with open(src, "rb") as f, loc.fs.open_output_stream(target) as out:
            digest, done = _copy_hashed(f, out, rel, progress)
    except OSError as exc:
        with contextlib.suppress(OSError):
            loc.fs.delete_file(target)
        raise DatasetError(f"{loc.name(rel)}: upload failed ({_short(exc)})") from None
    if digest != sha256:
        with contextlib.suppress(OSError):
            loc.fs.delete_file(target)
        raise DatasetError(
            f"{src}: sha256 {digest} does not match its manifest's {sha256}; not pushing "
            "a damaged dataset (run `lcpipe dataset verify`)"
        )
    if loc.local:
        loc.fs.move(target, final)
    return done


def push(
    dataset: str | os.PathLike[str], url: str, *, progress: Progress | None = None
) -> TransferReport:
    """Upload the local dataset ``dataset`` to ``url``: shards first, the manifest last."""
    folder = Path(dataset)
    manifest = load_manifest(folder)
    raw = (folder / MANIFEST_NAME).read_bytes()
    loc = locate(url)
    if loc.local and Path(loc.root).resolve() == folder.resolve():
        raise DatasetError(f"{url}: is the dataset itself")
    missing = [s.file for s in manifest.shards if not (folder / s.file).is_file()]
    if missing:
        raise DatasetError(f"{folder / missing[0]}: missing; not pushing an incomplete dataset")
    if _exists(loc, MANIFEST_NAME) is not None:
        there, _ = read_remote_manifest(loc)
        if there.dataset_id == manifest.dataset_id:
            return TransferReport(url, folder, manifest, [], [], 0, up_to_date=True)
        raise DatasetError(
            f"{loc.name(MANIFEST_NAME)}: holds another dataset ({there.name} version "
            f"{there.version}, id {there.dataset_id[:12]}); published datasets are immutable: "
            "push this one to a new URL"
        )
    sent: list[str] = []
    skipped: list[str] = []
    total = 0
    for s in manifest.shards:
        info = _exists(loc, s.file)
        if info is not None and info.size == s.size_bytes:
            skipped.append(s.file)  # a resumed push; pull checks every hash
            continue
        total += _upload(folder / s.file, loc, s.file, s.sha256, progress)
        sent.append(s.file)
    try:
        if loc.local:
            tmp = loc.path(MANIFEST_NAME + ".part")
            with loc.fs.open_output_stream(tmp) as out:
                out.write(raw)
            loc.fs.move(tmp, loc.path(MANIFEST_NAME))
        else:
            with loc.fs.open_output_stream(loc.path(MANIFEST_NAME)) as out:
                out.write(raw)
    except OSError as exc:
        raise DatasetError(f"{loc.name(MANIFEST_NAME)}: upload failed ({_short(exc)})") from None
    return TransferReport(url, folder, manifest, sent, skipped, total)


# -----------------------------------------------------------------------------------------------
# Pull
# -----------------------------------------------------------------------------------------------


def _download(loc: Location, rel: str, dst: Path, sha256: str, progress: Progress | None) -> int:
    part = dst.with_name(dst.name + ".part")
    try:
        with loc.fs.open_input_stream(loc.path(rel)) as src, open(part, "wb") as out:
            digest, done = _copy_hashed(src, out, rel, progress)
    except OSError as exc:
        part.unlink(missing_ok=True)
        raise DatasetError(f"{loc.name(rel)}: download failed ({_short(exc)})") from None
    if digest != sha256:
        part.unlink(missing_ok=True)
        raise DatasetError(
            f"{loc.name(rel)}: sha256 {digest} does not match the manifest's {sha256}: "
            "the stored copy is damaged (push the dataset again from a good copy)"
        )
    os.replace(part, dst)
    return done


def _interrupted_pull(folder: Path) -> bool:
    """Whether ``folder`` holds only what an interrupted pull leaves: ``shards/`` with shard
    files and ``*.part`` downloads, no manifest."""
    if [p.name for p in folder.iterdir()] != [SHARDS_DIR]:
        return False
    return all(
        p.is_file() and p.name.endswith((".mcap", ".part")) for p in (folder / SHARDS_DIR).iterdir()
    )


def pull(
    url: str,
    dest: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> TransferReport:
    """Download the dataset at ``url`` into the local folder ``dest``, checking every shard's
    sha256; the manifest is written last. A ``dest`` holding the same dataset is completed
    (shards already there with the right hash are kept)."""
    loc = locate(url)
    manifest, raw = read_remote_manifest(loc)
    folder = Path(dest)
    if loc.local and Path(loc.root).resolve() == folder.absolute().resolve():
        raise DatasetError(f"{dest}: is the dataset itself")
    resuming = False
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        try:
            here = load_manifest(folder)
        except (DatasetError, DataFormatError):
            here = None
        if here is not None and here.dataset_id == manifest.dataset_id:
            resuming = True
        elif here is None and _interrupted_pull(folder):
            resuming = True  # every shard already there is hash-checked below
        elif not overwrite:
            what = f"dataset {here.name} ({here.dataset_id[:12]})" if here else "files"
            raise DatasetError(f"{folder}: already holds {what}; pull into a new folder")
        elif here is None:
            raise DatasetError(f"{folder}: is not empty and not a dataset; refusing to delete it")
        else:
            shutil.rmtree(folder)
    (folder / SHARDS_DIR).mkdir(parents=True, exist_ok=True)
    got: list[str] = []
    kept: list[str] = []
    total = 0
    for s in manifest.shards:
        dst = folder / s.file
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.is_file() and dst.stat().st_size == s.size_bytes and sha256_file(dst) == s.sha256:
            kept.append(s.file)
            continue
        total += _download(loc, s.file, dst, s.sha256, progress)
        got.append(s.file)
    if not resuming or not (folder / MANIFEST_NAME).exists():
        fd, tmp = tempfile.mkstemp(prefix=".manifest.", suffix=".tmp", dir=folder)
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
        os.replace(tmp, folder / MANIFEST_NAME)
    return TransferReport(url, folder, manifest, got, kept, total, up_to_date=not got)


# -----------------------------------------------------------------------------------------------
# Resolving a path or URL for the trainer and the evaluator
# -----------------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """Where pulled datasets are cached (see the module docstring)."""
    if os.environ.get("LCPIPE_CACHE_DIR"):
        return Path(os.environ["LCPIPE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "lcpipe" / "datasets"


def resolve_dataset(
    path_or_url: str | os.PathLike[str], cache_dir: str | os.PathLike[str] | None = None
) -> Path:
    """A local dataset folder for a path or URL.

    A local path or ``file://`` URL is returned as the folder it names (read in place). An
    ``s3://`` URL is pulled into ``<cache_dir>/<dataset_id>`` unless a copy is there already
    (concurrent callers each pull into a private folder and the first rename wins).
    """
    text = str(path_or_url)
    if not is_url(text) or text.startswith("file://"):
        return Path(locate(text).root) if text.startswith("file://") else Path(text)
    loc = locate(text)
    manifest, _ = read_remote_manifest(loc)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    final = cache / manifest.dataset_id
    if (final / MANIFEST_NAME).is_file():
        with contextlib.suppress(DatasetError, DataFormatError):
            if load_manifest(final).dataset_id == manifest.dataset_id:
                return final
    cache.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{manifest.dataset_id[:16]}.", dir=cache))
    try:
        pull(text, work, overwrite=True)
        try:
            os.rename(work, final)
        except OSError:
            if not (final / MANIFEST_NAME).is_file():  # a broken leftover: replace it
                shutil.rmtree(final, ignore_errors=True)
                os.rename(work, final)
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)
    return final


__all__ = [
    "Location",
    "TransferReport",
    "default_cache_dir",
    "is_url",
    "locate",
    "pull",
    "push",
    "read_remote_manifest",
    "resolve_dataset",
]
