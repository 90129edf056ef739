"""Datasets: a folder of MCAP shards described by a ``manifest.json``.

Layout::

    datasets/<name>/
        manifest.json      the Manifest below (written atomically, under a lock)
        .manifest.lock     fcntl lock file: processes adding shards at once take turns
        shards/*.mcap      one file per (config, seed, shard index) task

The manifest records the format version, name and version, creation time, lcpipe version, the
resolved config (JSON) and its hash, the behaviour policy, the seeds, every shard's file name,
size, sha256 and message/step/episode/row counts, the train/eval split rule and a ``dataset_id``
(a hash over the shards' sha256s, so two datasets with the same content have the same id).

The train/eval split is by episode and needs no list: an episode of shard ``i`` with id ``e``
is held out for evaluation when ``splitmix64(splitmix64(i) ^ e) / 2**64 < eval_fraction``
(:func:`is_eval_episode`), so it is stable across machines, shard orders and re-runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

import lcpipe
from lcpipe.errors import DataFormatError, DatasetError, LcpipeError

from .reader import read_shard
from .schemas import FORMAT_VERSION, TOPICS
from .writer import topic_key

MANIFEST_NAME = "manifest.json"
LOCK_NAME = ".manifest.lock"
SHARDS_DIR = "shards"
SPLIT_RULE = "splitmix64(splitmix64(shard_index) ^ episode_id) / 2**64 < eval_fraction"


# -----------------------------------------------------------------------------------------------
# Train/eval split
# -----------------------------------------------------------------------------------------------


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser (Steele, Lea, Flood 2014) on a uint64 array, wrapping arithmetic."""
    z = x + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def is_eval_episode(
    shard_index: int, episode_ids: np.ndarray | int, eval_fraction: float
) -> np.ndarray:
    """Whether each episode of a shard is in the eval split (bool array, vectorized)."""
    ids = np.atleast_1d(np.asarray(episode_ids, dtype=np.uint64))
    with np.errstate(over="ignore"):
        key = _splitmix64(np.asarray([shard_index], dtype=np.uint64)) ^ ids
        u = (_splitmix64(key) >> np.uint64(11)).astype(np.float64) * 2.0**-53
    return u < eval_fraction


# -----------------------------------------------------------------------------------------------
# Manifest
# -----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ShardEntry:
    """One shard in a manifest."""

    file: str  # relative to the dataset folder, e.g. "shards/shard-00000.mcap"
    shard_index: int
    seed: int
    size_bytes: int
    sha256: str
    steps: int
    episodes: int
    messages: dict[str, int]  # per topic
    rows: dict[str, int]  # per topic
    stats: dict[str, Any] = dataclasses.field(default_factory=dict)  # the caller's extra counts


@dataclasses.dataclass(frozen=True)
class Manifest:
    """The contents of ``manifest.json``."""

    format_version: int
    name: str
    version: str
    created: str  # ISO 8601, UTC
    lcpipe_version: str
    config: dict[str, Any]  # the resolved config
    config_hash: str  # sha256 of the canonical config JSON
    behaviour_policy: str
    eval_fraction: float
    split_rule: str
    seeds: list[int]
    shards: list[ShardEntry]
    dataset_id: str

    def is_eval(self, shard_index: int, episode_ids: np.ndarray | int) -> np.ndarray:
        """Eval-split mask of a shard's episodes (see :func:`is_eval_episode`)."""
        return is_eval_episode(shard_index, episode_ids, self.eval_fraction)

    def totals(self) -> dict[str, Any]:
        """Steps, episodes, and rows per topic summed over the shards."""
        rows: dict[str, int] = {}
        for s in self.shards:
            for t, n in s.rows.items():
                rows[t] = rows.get(t, 0) + n
        return {
            "shards": len(self.shards),
            "steps": sum(s.steps for s in self.shards),
            "episodes": sum(s.episodes for s in self.shards),
            "rows": rows,
            "size_bytes": sum(s.size_bytes for s in self.shards),
        }

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        data["totals"] = self.totals()
        return json.dumps(data, indent=2, sort_keys=False) + "\n"


def dataset_id(shards: list[ShardEntry]) -> str:
    """Content hash of a dataset: sha256 over its shards' sha256s, sorted."""
    return hashlib.sha256("\n".join(sorted(s.sha256 for s in shards)).encode()).hexdigest()


def _manifest_path(path: Path) -> Path:
    return path if path.name == MANIFEST_NAME else path / MANIFEST_NAME


_REQUIRED: dict[str, type | tuple[type, ...]] = {
    "name": str,
    "version": str,
    "created": str,
    "lcpipe_version": str,
    "config": dict,
    "config_hash": str,
    "behaviour_policy": str,
    "eval_fraction": (int, float),
    "split_rule": str,
    "seeds": list,
    "shards": list,
    "dataset_id": str,
}
_SHARD_REQUIRED: dict[str, type] = {
    "file": str,
    "shard_index": int,
    "seed": int,
    "size_bytes": int,
    "sha256": str,
    "steps": int,
    "episodes": int,
    "messages": dict,
    "rows": dict,
}


def _parse_manifest(data: Any, file: Path) -> Manifest:
    if not isinstance(data, dict):
        raise DataFormatError(f"{file}: not a dataset manifest (expected a JSON object)")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise DataFormatError(
            f"{file}: dataset format_version {version!r} is not the version this lcpipe "
            f"({lcpipe.__version__}) reads ({FORMAT_VERSION}); upgrade lcpipe (or convert the "
            "dataset) to read it"
        )
    for key, tp in _REQUIRED.items():
        if not isinstance(data.get(key), tp):
            raise DataFormatError(f"{file}: field {key!r} is missing or invalid: {data.get(key)!r}")
    shards = []
    for i, raw in enumerate(data["shards"]):
        for key, tp in _SHARD_REQUIRED.items():
            if not isinstance(raw, dict) or not isinstance(raw.get(key), tp):
                bad = raw.get(key) if isinstance(raw, dict) else raw
                raise DataFormatError(f"{file}: shards[{i}].{key} is missing or invalid: {bad!r}")
        stats = raw.get("stats", {})
        if not isinstance(stats, dict):
            raise DataFormatError(f"{file}: shards[{i}].stats is invalid: {stats!r}")
        shards.append(ShardEntry(**{k: raw[k] for k in _SHARD_REQUIRED}, stats=stats))
    kwargs = {k: data[k] for k in _REQUIRED}
    kwargs["eval_fraction"] = float(kwargs["eval_fraction"])
    manifest = Manifest(format_version=version, **kwargs | {"shards": shards})
    if manifest.dataset_id != dataset_id(shards):
        raise DataFormatError(
            f"{file}: dataset_id {manifest.dataset_id} does not match its shards' hashes "
            "(the manifest was edited by hand?)"
        )
    return manifest


def load_manifest(path: str | os.PathLike[str]) -> Manifest:
    """Read and validate a dataset's manifest (``path`` is the folder or ``manifest.json``).

    Raises :class:`DatasetError` if there is none, :class:`DataFormatError` if it is malformed
    or of an unknown format version.
    """
    file = _manifest_path(Path(path))
    try:
        text = file.read_text()
    except FileNotFoundError:
        raise DatasetError(f"{file.parent}: not a dataset (no {MANIFEST_NAME})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{file}: not valid JSON ({exc})") from None
    return _parse_manifest(data, file)


def _write_manifest(folder: Path, manifest: Manifest) -> None:
    """Atomic replace: write a temporary file in the folder, fsync, rename over the manifest."""
    fd, tmp = tempfile.mkstemp(prefix=".manifest.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(manifest.to_json())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, folder / MANIFEST_NAME)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Exclusive advisory lock on the dataset (``fcntl.flock`` on ``.manifest.lock``)."""
    with open(folder / LOCK_NAME, "a") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)


# -----------------------------------------------------------------------------------------------
# Creating and filling a dataset
# -----------------------------------------------------------------------------------------------


def create_dataset(
    path: str | os.PathLike[str],
    name: str,
    config_json: str,
    behaviour_policy: str,
    overwrite: bool = False,
    *,
    version: str = "1",
    eval_fraction: float = 0.1,
) -> Manifest:
    """Create an empty dataset folder ``path`` (with ``shards/``) and its manifest.

    ``config_json`` is the canonical JSON of the resolved config (``lcpipe.config.to_json``);
    its sha256 is the ``config_hash`` every shard must carry. Refuses an existing non-empty
    folder unless ``overwrite`` (which only ever deletes a folder that is a dataset).
    """
    folder = Path(path)
    try:
        config = json.loads(config_json)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{folder}: config_json is not valid JSON ({exc})") from None
    if not isinstance(config, dict):
        raise DatasetError(f"{folder}: config_json must be a JSON object")
    if not 0.0 <= eval_fraction <= 1.0:
        raise DatasetError(f"{folder}: eval_fraction={eval_fraction} must be within [0, 1]")
    if folder.exists() and any(folder.iterdir()):
        if not overwrite:
            raise DatasetError(
                f"{folder}: already exists and is not empty; choose another name or overwrite "
                "it explicitly"
            )
        if not (folder / MANIFEST_NAME).exists():
            raise DatasetError(
                f"{folder}: is not empty and not a dataset (no {MANIFEST_NAME}); refusing to "
                "delete it"
            )
        shutil.rmtree(folder)
    (folder / SHARDS_DIR).mkdir(parents=True, exist_ok=True)
    created = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    manifest = Manifest(
        format_version=FORMAT_VERSION,
        name=name,
        version=str(version),
        created=created,
        lcpipe_version=lcpipe.__version__,
        config=config,
        config_hash=hashlib.sha256(config_json.encode()).hexdigest(),
        behaviour_policy=behaviour_policy,
        eval_fraction=float(eval_fraction),
        split_rule=SPLIT_RULE,
        seeds=[],
        shards=[],
        dataset_id=dataset_id([]),
    )
    with _locked(folder):
        _write_manifest(folder, manifest)
    return manifest


def sha256_file(path: str | os.PathLike[str]) -> str:
    """sha256 hex digest of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _counts_from_summary(summary: Mapping[str, str]) -> dict[str, Any]:
    return {
        "steps": int(summary["steps"]),
        "episodes": int(summary["episodes"]),
        "messages": {t: int(summary[f"messages_{topic_key(t)}"]) for t in TOPICS},
        "rows": {t: int(summary[f"rows_{topic_key(t)}"]) for t in TOPICS},
    }


def add_shard(
    dataset_path: str | os.PathLike[str],
    shard_path: str | os.PathLike[str],
    seed: int,
    shard_index: int,
    counts: Mapping[str, Any] | None = None,
) -> ShardEntry:
    """Record a finished shard in the dataset's manifest (safe with concurrent callers).

    A shard outside ``<dataset>/shards/`` is copied in first. The shard must be complete, of
    this format version, and carry the dataset's ``config_hash``. ``counts`` may give
    ``steps``, ``episodes``, ``messages`` and ``rows`` (dicts per topic); whatever it leaves out
    is taken from the shard's ``lcpipe.shard_summary``. Any other (JSON-serializable) keys of
    ``counts`` are kept as the entry's ``stats``. Re-adding the same file replaces its
    entry (a re-run task); another file with the same shard index is refused.
    """
    folder = Path(dataset_path)
    manifest = load_manifest(folder)
    src = Path(shard_path)
    info = read_shard(src, topics=())
    if not info.complete or info.summary is None:
        raise DatasetError(f"{src}: shard is incomplete ({info.warning}); not adding it")
    shard_hash = info.metadata.get("config_hash")
    if shard_hash != manifest.config_hash:
        raise DatasetError(
            f"{src}: config_hash {shard_hash!r} differs from the dataset's "
            f"{manifest.config_hash!r}: the shard was made with another config"
        )
    merged = _counts_from_summary(info.summary) | dict(counts or {})
    stats = {k: v for k, v in merged.items() if k not in ("steps", "episodes", "messages", "rows")}
    try:
        json.dumps(stats)
    except TypeError as exc:
        raise DatasetError(f"{src}: counts are not JSON-serializable ({exc})") from None
    shards_dir = folder / SHARDS_DIR
    dst = shards_dir / src.name
    if src.resolve() != dst.resolve():
        shards_dir.mkdir(exist_ok=True)
        tmp = dst.with_name(dst.name + ".copying")
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    entry = ShardEntry(
        file=f"{SHARDS_DIR}/{dst.name}",
        shard_index=int(shard_index),
        seed=int(seed),
        size_bytes=dst.stat().st_size,
        sha256=sha256_file(dst),
        steps=int(merged["steps"]),
        episodes=int(merged["episodes"]),
        messages={t: int(n) for t, n in merged["messages"].items()},
        rows={t: int(n) for t, n in merged["rows"].items()},
        stats=stats,
    )
    with _locked(folder):
        current = load_manifest(folder)  # re-read under the lock: others may have added shards
        others = [s for s in current.shards if s.file != entry.file]
        clash = [s.file for s in others if s.shard_index == entry.shard_index]
        if clash:
            raise DatasetError(
                f"{folder}: shard index {shard_index} is already recorded as {clash[0]}; "
                f"not adding {entry.file}"
            )
        shards = sorted([*others, entry], key=lambda s: (s.shard_index, s.file))
        updated = dataclasses.replace(
            current,
            shards=shards,
            seeds=sorted({s.seed for s in shards}),
            dataset_id=dataset_id(shards),
        )
        _write_manifest(folder, updated)
    return entry


# -----------------------------------------------------------------------------------------------
# Verification
# -----------------------------------------------------------------------------------------------


def verify_dataset(path: str | os.PathLike[str]) -> list[str]:
    """Check every shard against the manifest; returns the problems found (empty if none).

    Per shard: the file exists, its size and sha256 match, it has its summary and footer, every
    chunk passes its CRC, it is of this format version with the dataset's config hash, and its
    message and row counts match both its own summary and the manifest. Also reports ``.mcap``
    files in ``shards/`` that the manifest does not list.
    """
    folder = Path(path)
    try:
        manifest = load_manifest(folder)
    except LcpipeError as exc:
        return [str(exc)]
    problems: list[str] = []
    listed = set()
    for s in manifest.shards:
        file = folder / s.file
        listed.add(file.name)
        if not file.is_file():
            problems.append(f"{file}: missing")
            continue
        size = file.stat().st_size
        if size != s.size_bytes:
            problems.append(f"{file}: size {size} bytes, manifest says {s.size_bytes}")
        digest = sha256_file(file)
        if digest != s.sha256:
            problems.append(f"{file}: sha256 {digest} does not match the manifest's {s.sha256}")
        try:
            data = read_shard(file, topics=tuple(TOPICS))
        except LcpipeError as exc:
            problems.append(str(exc))
            continue
        if data.warning:
            problems.append(data.warning)
        if data.summary is None:
            problems.append(f"{file}: no lcpipe.shard_summary record")
        elif not data.complete:
            problems.append(f"{file}: not complete (summary complete={data.summary['complete']})")
        if data.metadata.get("config_hash") != manifest.config_hash:
            problems.append(
                f"{file}: config_hash {data.metadata.get('config_hash')!r} differs from the "
                f"dataset's {manifest.config_hash!r}"
            )
        for topic in TOPICS:
            n_read = data.messages_read[topic]
            rows_read = len(data.columns[topic]["step"])
            if s.messages.get(topic) != n_read:
                problems.append(
                    f"{file}: {n_read} {topic} messages, manifest says {s.messages.get(topic)}"
                )
            if s.rows.get(topic) != rows_read:
                expected = s.rows.get(topic)
                problems.append(f"{file}: {rows_read} {topic} rows, manifest says {expected}")
            if data.summary is not None:
                key = f"messages_{topic_key(topic)}"
                if data.summary.get(key) != str(n_read):
                    problems.append(
                        f"{file}: {n_read} {topic} messages, its summary says "
                        f"{data.summary.get(key)}"
                    )
        steps = data.messages_read["/traffic"]
        if s.steps != steps:
            problems.append(f"{file}: {steps} steps, manifest says {s.steps}")
    shards_dir = folder / SHARDS_DIR
    if shards_dir.is_dir():
        for extra in sorted(p.name for p in shards_dir.glob("*.mcap") if p.name not in listed):
            problems.append(f"{shards_dir / extra}: not listed in the manifest")
    return problems


__all__ = [
    "LOCK_NAME",
    "MANIFEST_NAME",
    "SHARDS_DIR",
    "SPLIT_RULE",
    "Manifest",
    "ShardEntry",
    "add_shard",
    "create_dataset",
    "dataset_id",
    "is_eval_episode",
    "load_manifest",
    "sha256_file",
    "verify_dataset",
]
