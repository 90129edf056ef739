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
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

import lcpipe
from lcpipe.errors import DataFormatError, DatasetError, LcpipeError
from lcpipe.hashing import splitmix64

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


def is_eval_episode(
    shard_index: int, episode_ids: np.ndarray | int, eval_fraction: float
) -> np.ndarray:
    """Whether each episode of a shard is in the eval split (bool array, vectorized)."""
    ids = np.atleast_1d(np.asarray(episode_ids, dtype=np.uint64))
    with np.errstate(over="ignore"):
        key = splitmix64(np.asarray([shard_index], dtype=np.uint64)) ^ ids
        u = (splitmix64(key) >> np.uint64(11)).astype(np.float64) * 2.0**-53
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
    # Optional fields (omitted from the JSON when they hold their default):
    #: sha256 of the shard's own config (set in merged datasets; None = the manifest's).
    config_hash: str | None = None
    #: shard index the train/eval split uses (the index in the shard's own metadata, kept when
    #: a merge renumbers ``shard_index``); None = ``shard_index``.
    split_index: int | None = None
    #: where a merged shard came from: dataset_id, name, version, shard_index, file, policy.
    source: dict[str, Any] | None = None
    #: rewritten from the intact chunks of a truncated/corrupt/unfinished file (``recover``).
    recovered: bool = False
    #: episode ids with rows lost in the recovery (no final row, or a gap in step_index).
    partial_episodes: list[int] = dataclasses.field(default_factory=list)

    @property
    def split_key(self) -> int:
        """The shard index of the train/eval split rule (``split_index`` or ``shard_index``)."""
        return self.shard_index if self.split_index is None else self.split_index

    def to_dict(self) -> dict[str, Any]:
        """The entry as written in ``manifest.json`` (optional fields only when set)."""
        data = dataclasses.asdict(self)
        for key, (_, default) in _SHARD_OPTIONAL.items():
            if key != "stats" and data[key] == default:
                del data[key]
        return data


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
    # Optional fields (omitted from the JSON when they hold their default):
    #: every shard config by config_hash, when the shards do not all share ``config`` (merge).
    configs: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    #: what this dataset was derived from (merge sources, or the dataset a split rewrote).
    derived_from: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    def is_eval(self, shard_index: int, episode_ids: np.ndarray | int) -> np.ndarray:
        """Eval-split mask of a shard's episodes (see :func:`is_eval_episode`); pass the
        entry's :attr:`ShardEntry.split_key` (or use :meth:`is_eval_entry`)."""
        return is_eval_episode(shard_index, episode_ids, self.eval_fraction)

    def is_eval_entry(self, entry: ShardEntry, episode_ids: np.ndarray | int) -> np.ndarray:
        """Eval-split mask of the episodes of shard ``entry`` (by its split key)."""
        return is_eval_episode(entry.split_key, episode_ids, self.eval_fraction)

    def shard_config_hash(self, entry: ShardEntry) -> str:
        """The config hash a shard must carry."""
        return entry.config_hash or self.config_hash

    def shard_config(self, entry: ShardEntry) -> dict[str, Any]:
        """The resolved config of one shard."""
        return self.configs.get(self.shard_config_hash(entry), self.config)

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
        data["shards"] = [s.to_dict() for s in self.shards]
        for key in ("configs", "derived_from"):
            if not data[key]:
                del data[key]
        data["totals"] = self.totals()
        return json.dumps(data, indent=2, sort_keys=False) + "\n"


DEFAULT_EVAL_FRACTION = 0.1


def dataset_id(shards: list[ShardEntry], eval_fraction: float = DEFAULT_EVAL_FRACTION) -> str:
    """Content hash of a dataset: sha256 over its shards' sha256s, sorted, one per line, then a
    line ``eval_fraction=<f>`` when the split fraction is not the default 0.1 (the split is part
    of what a reader gets; the shard index the split uses is in each shard's own metadata)."""
    lines = sorted(s.sha256 for s in shards)
    if float(eval_fraction) != DEFAULT_EVAL_FRACTION:
        lines.append(f"eval_fraction={float(eval_fraction)!r}")
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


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


_SHARD_OPTIONAL: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "stats": (dict, {}),
    "config_hash": (str, None),
    "split_index": (int, None),
    "source": (dict, None),
    "recovered": (bool, False),
    "partial_episodes": (list, []),
}


def _check_shard_file(name: str, file: Path | str, i: int) -> None:
    """A shard's file must be a plain relative path inside the dataset folder (a manifest from
    elsewhere must not make a pull write outside its destination)."""
    parts = Path(name).parts
    if not parts or Path(name).is_absolute() or ".." in parts or "\\" in name:
        raise DataFormatError(f"{file}: shards[{i}].file {name!r} is not a path inside the dataset")


def parse_manifest(data: Any, file: Path | str) -> Manifest:
    """Validate a manifest already parsed from JSON (``file`` names it in errors)."""
    return _parse_manifest(data, file)


def _parse_manifest(data: Any, file: Path | str) -> Manifest:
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
        optional: dict[str, Any] = {}
        for key, (tp, default) in _SHARD_OPTIONAL.items():
            value = raw.get(key, default)
            if value is not default and not isinstance(value, tp):
                raise DataFormatError(f"{file}: shards[{i}].{key} is invalid: {value!r}")
            optional[key] = value
        _check_shard_file(raw["file"], file, i)
        shards.append(ShardEntry(**{k: raw[k] for k in _SHARD_REQUIRED}, **optional))
    kwargs = {k: data[k] for k in _REQUIRED}
    kwargs["eval_fraction"] = float(kwargs["eval_fraction"])
    for key in ("configs", "derived_from"):
        value = data.get(key, {} if key == "configs" else [])
        if not isinstance(value, dict if key == "configs" else list):
            raise DataFormatError(f"{file}: field {key!r} is invalid: {value!r}")
        kwargs[key] = value
    manifest = Manifest(format_version=version, **kwargs | {"shards": shards})
    if manifest.dataset_id != dataset_id(shards, manifest.eval_fraction):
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
        if not file.parent.exists():
            raise DatasetError(f"{file.parent}: not a dataset (no such folder)") from None
        raise DatasetError(f"{file.parent}: not a dataset (no {MANIFEST_NAME})") from None
    except (NotADirectoryError, IsADirectoryError):
        raise DatasetError(f"{file.parent}: not a dataset folder") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{file}: cannot read it ({exc})") from None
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
    if folder.exists() and not folder.is_dir():
        raise DatasetError(f"{folder}: exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    # The emptiness check and the first manifest happen under the lock, so two runs creating
    # the same dataset at once cannot both create it: the second one sees the first's manifest.
    with _locked(folder):
        present = [p for p in folder.iterdir() if p.name != LOCK_NAME]
        if present:
            if not overwrite:
                raise DatasetError(
                    f"{folder}: already exists and is not empty; choose another name or "
                    "overwrite it explicitly"
                )
            if not (folder / MANIFEST_NAME).exists():
                raise DatasetError(
                    f"{folder}: is not empty and not a dataset (no {MANIFEST_NAME}); refusing to "
                    "delete it"
                )
            writing = sorted((folder / SHARDS_DIR).glob("*.tmp"))
            if writing:
                raise DatasetError(
                    f"{writing[0]}: a shard is being written into {folder} (another simulate "
                    "running?); not overwriting it (delete the *.tmp files if nothing is running)"
                )
            for p in present:
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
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
            dataset_id=dataset_id([], eval_fraction),
        )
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
    if shard_hash != manifest.config_hash and shard_hash not in manifest.configs:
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
        config_hash=None if shard_hash == manifest.config_hash else shard_hash,
        split_index=_own_index(info.metadata, int(shard_index)),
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
        _write_manifest(folder, with_shards(current, shards))
    return entry


def _own_index(metadata: Mapping[str, str], shard_index: int) -> int | None:
    """The split index to record: the shard's own ``shard_index`` if it differs from the one
    it gets in the manifest (so the split stays the one its episodes were made with)."""
    try:
        own = int(metadata.get("shard_index", shard_index))
    except ValueError:
        return None
    return None if own == shard_index else own


def with_shards(manifest: Manifest, shards: list[ShardEntry], **changes: Any) -> Manifest:
    """``manifest`` holding ``shards`` (sorted by index): seeds and dataset_id recomputed."""
    shards = sorted(shards, key=lambda s: (s.shard_index, s.file))
    updated = dataclasses.replace(manifest, shards=shards, **changes)
    return dataclasses.replace(
        updated,
        seeds=sorted({s.seed for s in shards}),
        dataset_id=dataset_id(shards, updated.eval_fraction),
    )


def update_manifest(
    path: str | os.PathLike[str], change: Callable[[Manifest], Manifest]
) -> Manifest:
    """Re-read the manifest under the dataset's lock, apply ``change`` and write the result
    atomically (the way every writer of a manifest takes turns)."""
    folder = Path(path)
    load_manifest(folder)  # a clear error before taking a lock in a folder that is no dataset
    with _locked(folder):
        updated = change(load_manifest(folder))
        _write_manifest(folder, updated)
    return updated


def write_manifest(path: str | os.PathLike[str], manifest: Manifest) -> None:
    """Write ``manifest`` as the manifest of the folder ``path`` (atomically, under its lock)."""
    folder = Path(path)
    with _locked(folder):
        _write_manifest(folder, manifest)


# -----------------------------------------------------------------------------------------------
# Verification
# -----------------------------------------------------------------------------------------------


def verify_dataset(path: str | os.PathLike[str]) -> list[str]:
    """Check every shard against the manifest; returns the problems found (empty if none).

    Per shard: the file exists, its size and sha256 match, it has its summary and footer, every
    chunk passes its CRC, it is of this format version with its config hash, its own
    ``shard_index`` is the one its split uses, and its message and row counts match both its own
    summary and the manifest. A shard recorded as ``recovered`` must carry the recovery's
    summary (``complete=false``, ``recovered=true``, the same partial episodes). Also reports
    ``.mcap`` files in ``shards/`` that the manifest does not list.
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
        problems += verify_shard(file, s, manifest)
    shards_dir = folder / SHARDS_DIR
    if shards_dir.is_dir():
        for extra in sorted(p.name for p in shards_dir.glob("*.mcap") if p.name not in listed):
            if extra.endswith(".incomplete.mcap"):
                problems.append(
                    f"{shards_dir / extra}: unfinished shard of an interrupted run, not listed in "
                    "the manifest (`lcpipe dataset recover` adds what it holds)"
                )
            else:
                problems.append(f"{shards_dir / extra}: not listed in the manifest")
    return problems


def verify_shard(file: Path, s: ShardEntry, manifest: Manifest) -> list[str]:
    """The problems of one shard file against its manifest entry (see :func:`verify_dataset`)."""
    if not file.is_file():
        return [f"{file}: missing"]
    problems: list[str] = []
    size = file.stat().st_size
    if size != s.size_bytes:
        problems.append(f"{file}: size {size} bytes, manifest says {s.size_bytes}")
    digest = sha256_file(file)
    if digest != s.sha256:
        problems.append(f"{file}: sha256 {digest} does not match the manifest's {s.sha256}")
    try:
        data = read_shard(file, topics=tuple(TOPICS))
    except LcpipeError as exc:
        return [*problems, str(exc)]
    summary = data.summary
    recovered = summary is not None and summary.get("recovered") == "true"
    if data.recovered and data.warning:
        problems.append(data.warning)
    if summary is None:
        problems.append(f"{file}: no lcpipe.shard_summary record")
    elif s.recovered:
        if not recovered or data.recovered:
            problems.append(f"{file}: manifest says recovered, the file holds no valid recovery")
        elif _ids(summary.get("partial_episodes", "")) != list(s.partial_episodes):
            problems.append(f"{file}: partial episodes differ from the manifest's")
    elif not data.complete:
        problems.append(f"{file}: not complete (summary complete={summary['complete']})")
    expected_hash = manifest.shard_config_hash(s)
    if data.metadata.get("config_hash") != expected_hash:
        problems.append(
            f"{file}: config_hash {data.metadata.get('config_hash')!r} differs from the "
            f"manifest's {expected_hash!r}"
        )
    own = data.metadata.get("shard_index")
    if own is not None and own != str(s.split_key):
        problems.append(
            f"{file}: its own shard_index is {own}, the manifest splits it as {s.split_key}"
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
        if summary is not None:
            key = f"messages_{topic_key(topic)}"
            if summary.get(key) != str(n_read):
                problems.append(
                    f"{file}: {n_read} {topic} messages, its summary says {summary.get(key)}"
                )
    # a recovered shard may lack some steps on some topics: its steps are those on every topic
    steps = int(summary["steps"]) if recovered and summary else data.messages_read["/traffic"]
    if s.steps != steps:
        problems.append(f"{file}: {steps} steps, manifest says {s.steps}")
    return problems


def _ids(text: str) -> list[int]:
    """Episode ids from their comma-separated form in a summary record."""
    return [int(x) for x in text.split(",") if x]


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
    "parse_manifest",
    "sha256_file",
    "update_manifest",
    "verify_dataset",
    "verify_shard",
    "with_shards",
    "write_manifest",
]
