"""Recovery: rewrite a truncated, corrupt or unfinished shard from its intact chunks.

Like ``mcap recover``, but episode-aware and recorded in the dataset:

1. The damaged file is scanned linearly from its start (the reader's recovery path: records in
   file order, every chunk decompressed and CRC-checked, unreadable bytes skipped by searching
   for the next chunk header). Every message of every intact chunk is kept, byte for byte, with
   its log and publish times; a chunk that fails is lost whole.
2. A new file is written with the stock MCAP writer: the same header, schemas (regenerated from
   the format's own tables: the originals may have been in a lost chunk), channel ids, the
   original ``lcpipe.shard`` metadata record, then one chunk per intact original chunk, in the
   original order (so the chunk groups — ``/traffic``; ``/agents`` with ``/events``; ``/scene``
   with ``/road`` — stay as they were), then a ``lcpipe.shard_summary`` with ``complete=false``,
   ``recovered=true``, the counts of what was kept, ``partial_episodes`` (comma-separated ids of
   episodes that lost rows: no final row, or a gap in ``step_index``), what was lost where it is
   known, and a summary section and footer. It is written beside the damaged file and renamed
   over its final name; the damaged file is kept as ``<name>.orig`` unless asked otherwise.
3. In a dataset, the shard's manifest entry is replaced (sha256, size, counts, stats recomputed
   from the kept rows, ``recovered: true``, ``partial_episodes``), or, for a ``*.incomplete.mcap``
   left by an interrupted ``simulate`` (a valid MCAP whose summary says ``complete=false``) or a
   ``*.mcap.tmp`` of a killed writer, added under its final name ``shard_XXXXX.mcap``.

A recovered shard's steps are those with a message on every step topic: after a cut, one chunk
group may hold a few steps more than another. The replay loader pairs rows by ``step_index`` of
the same episode, so a partial episode contributes its intact transitions and never a terminal
one it does not have (``LoadReport.cut_episodes`` counts them).
"""

from __future__ import annotations

import dataclasses
import mmap
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

import lcpipe
from lcpipe.errors import DataFormatError, DatasetError

from .dataset import (
    MANIFEST_NAME,
    SHARDS_DIR,
    Manifest,
    ShardEntry,
    load_manifest,
    sha256_file,
    update_manifest,
    with_shards,
)
from .episodes import episode_table, lane_change_counts
from .foxglove import SCENE_SCHEMA_NAME, scene_schema_data
from .reader import (
    _MESSAGE_HEADER,
    _RECORD_HEADER,
    MAGIC,
    OP_CHANNEL,
    OP_MESSAGE,
    OP_SCHEMA,
    _MalformedError,
    _Reader,
    _TopicColumns,
)
from .schemas import MESSAGES, TOPICS, schema_data
from .writer import (
    CHANNEL_IDS,
    ROAD_TOPIC,
    SCENE_TOPIC,
    SHARD_METADATA,
    SUMMARY_METADATA,
    _end_chunk,
    topic_key,
)

#: (channel id, log time, publish time, data) of one salvaged message.
Message = tuple[int, int, int, bytes]


@dataclasses.dataclass
class Salvage:
    """What a linear scan of a shard file found intact."""

    path: Path
    size: int
    metadata: dict[str, str] | None
    summary: dict[str, str] | None  # the file's own summary record (an unfinished writer's)
    chunks: list[list[Message]]  # the messages of each intact chunk, in file order
    bad_chunks: int
    bytes_unreadable: int
    notes: list[str]
    channel_topics: set[str] = dataclasses.field(default_factory=set)  # of the channel records

    def summary_topics(self) -> set[str]:
        """Topics the file's own summary counts messages of (``/scene``, ``/road`` of a foxglove
        shard)."""
        if self.summary is None:
            return set()
        return {t for t in CHANNEL_IDS if f"messages_{topic_key(t)}" in self.summary}


class _Salvager(_Reader):
    """The reader's linear scan, keeping every intact chunk's messages raw."""

    def __init__(self, path: Path, buf: Any) -> None:
        super().__init__(path, buf, ())
        self.kept: list[list[Message]] = []

    def read_chunk(self, start: int, length: int) -> None:
        records = self.decompress_chunk(start, length)
        try:
            if records is None:
                raise _MalformedError("chunk failed its CRC or does not decompress")
            messages = self._messages(records)
        except (_MalformedError, struct.error, IndexError, UnicodeDecodeError):
            self.bad_chunks += 1
            self.unreadable += length
            return
        self.chunks_read += 1
        self.kept.append(messages)

    def parse_chunk_records(self, records: bytes) -> None:  # a message outside any chunk
        self.kept.append(self._messages(records))

    def _messages(self, records: bytes) -> list[Message]:
        out: list[Message] = []
        pos, end = 0, len(records)
        while pos < end:
            opcode, length = _RECORD_HEADER.unpack_from(records, pos)
            body, stop = pos + 9, pos + 9 + length
            if stop > end:
                raise _MalformedError("record runs past the end of its chunk")
            if opcode == OP_MESSAGE:
                channel_id, _, log_time, publish_time = _MESSAGE_HEADER.unpack_from(records, body)
                out.append((channel_id, log_time, publish_time, bytes(records[body + 22 : stop])))
            elif opcode == OP_SCHEMA:
                self.on_schema(records[body:stop])
            elif opcode == OP_CHANNEL:
                self.on_channel(records[body:stop])
            pos = stop
        return out


def salvage(path: str | os.PathLike[str]) -> Salvage:
    """Scan ``path`` in file order and keep every message of every intact chunk."""
    path = Path(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            raise DataFormatError(f"{path}: not an MCAP file (bad magic); nothing to recover")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            scan = _Salvager(path, mm)
            scan.read_linear()
            scan.buf = b""
    return Salvage(
        path=path,
        size=size,
        metadata=scan.metadata,
        summary=scan.summary,
        chunks=scan.kept,
        bad_chunks=scan.bad_chunks,
        bytes_unreadable=scan.unreadable,
        notes=scan.notes,
        channel_topics={topic for _, topic in scan.channels.values()},
    )


@dataclasses.dataclass
class ShardRecovery:
    """What recovering one shard kept and lost (``None``: the original count is unknown —
    a truncated file not listed in a manifest has no record of what it held)."""

    source: Path  # the damaged file
    path: Path  # the rewritten file
    kept_messages: dict[str, int]
    lost_messages: dict[str, int | None]
    steps: int
    episodes_kept: int  # with every row
    partial_episodes: list[int]
    episodes_lost: int | None  # started, with no row left
    bytes_unreadable: int
    chunks_kept: int
    chunks_lost: int
    action: str  # "rewritten" | "added" | "written" | "intact"
    entry: ShardEntry | None = None

    def line(self) -> str:
        """One line for the user."""
        kept = ", ".join(f"{n} {t}" for t, n in self.kept_messages.items())
        lost = ", ".join(f"{'?' if n is None else n} {t}" for t, n in self.lost_messages.items())
        ep_lost = "?" if self.episodes_lost is None else str(self.episodes_lost)
        return (
            f"{self.path}: {self.action} from {self.source.name}: kept {kept} messages "
            f"({self.chunks_kept} intact chunks, {self.steps} steps), lost {lost} "
            f"({self.chunks_lost} bad chunks, {self.bytes_unreadable} bytes unreadable); "
            f"episodes: {self.episodes_kept} whole, {len(self.partial_episodes)} partial, "
            f"{ep_lost} lost"
        )


def _columns(chunks: list[list[Message]]) -> tuple[dict[str, dict[str, np.ndarray]], dict]:
    """Decode the salvaged step messages: columns per topic, and per topic its log times."""
    topic_of = {c: t for t, c in CHANNEL_IDS.items()}
    acc = {t: _TopicColumns(spec) for t, spec in TOPICS.items()}
    times: dict[str, list[int]] = {t: [] for t in CHANNEL_IDS}
    for messages in chunks:
        by_topic: dict[str, list[bytes]] = {}
        for channel_id, log_time, _, data in messages:
            topic = topic_of.get(channel_id)
            if topic is None:
                continue
            times[topic].append(log_time)
            by_topic.setdefault(topic, []).append(data)
        for topic, datas in by_topic.items():
            if topic not in acc:
                continue
            buf = b"".join(datas)
            ends = np.cumsum([len(d) for d in datas]).tolist()
            acc[topic].add_chunk(buf, [0, *ends[:-1]], ends)
    try:
        columns = {t: a.finish() for t, a in acc.items()}
    except DataFormatError as exc:
        raise DataFormatError(f"salvaged messages do not decode: {exc}") from exc
    return columns, times


def _target_name(path: Path) -> str:
    """``shard_00001.mcap`` for a damaged file, ``*.incomplete.mcap`` or ``*.mcap.tmp``."""
    name = path.name
    for suffix in (".tmp", ".orig"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    if name.endswith(".incomplete.mcap"):
        name = name[: -len(".incomplete.mcap")] + ".mcap"
    return name


def rewrite(
    scan: Salvage,
    out: Path,
    original: dict[str, int] | None = None,
    original_episodes: int | None = None,
) -> tuple[ShardRecovery, dict[str, Any]]:
    """Write the salvaged messages of ``scan`` into a valid shard ``out`` (see the module
    docstring). ``original`` gives the messages per topic the shard held before the damage (from
    its manifest entry) and ``original_episodes`` the episodes it had started, when known; the
    file's own summary is used otherwise. Returns the report and the counts for the manifest."""
    if scan.metadata is None:
        raise DataFormatError(
            f"{scan.path}: its {SHARD_METADATA} metadata record was lost (the file is cut before "
            "it); nothing says what the shard is, so it cannot be recovered"
        )
    columns, times = _columns(scan.chunks)
    step_times = [set(times[t]) for t in TOPICS]
    steps = len(set.intersection(*step_times)) if step_times else 0
    agents = columns["/agents"]
    episodes = episode_table(agents, float(scan.metadata.get("dt_s", "0.1")))
    partial = [int(i) for i in episodes["episode_id"][episodes["partial"]]]
    kept_messages = {t: len(times[t]) for t in TOPICS}
    # a foxglove shard: its channel records, summary or messages say so. /road comes with
    # /scene, except in a shard written before /road existed (no /road channel or summary count)
    known = scan.channel_topics | scan.summary_topics()
    has_scene = bool(times[SCENE_TOPIC] or times[ROAD_TOPIC]) or SCENE_TOPIC in known
    has_road = bool(times[ROAD_TOPIC]) or ROAD_TOPIC in known
    if has_scene and not known:  # channel records and summary both lost: assume the writer's
        has_road = True
    if has_scene:
        kept_messages[SCENE_TOPIC] = len(times[SCENE_TOPIC])
    if has_road:
        kept_messages[ROAD_TOPIC] = len(times[ROAD_TOPIC])
    rows = {t: len(columns[t]["step"]) for t in TOPICS}
    if original is None and scan.summary is not None:
        original = {
            t: int(scan.summary.get(f"messages_{topic_key(t)}", "0")) for t in kept_messages
        }
    if original_episodes is None and scan.summary is not None:
        original_episodes = int(scan.summary.get("episodes", "0"))
    lost: dict[str, int | None] = {
        t: None if original is None or t not in original else max(original[t] - n, 0)
        for t, n in kept_messages.items()
    }
    n_episodes = len(episodes["episode_id"])
    episodes_lost = None if original_episodes is None else max(original_episodes - n_episodes, 0)
    summary = {
        "complete": "false",
        "recovered": "true",
        "recovered_from": scan.path.name,
        "steps": str(steps),
        "episodes": str(int(np.count_nonzero(agents["step_index"] == 0))),
        "episodes_finished": str(int(np.count_nonzero(agents["final"]))),
        "partial_episodes": ",".join(map(str, partial)),
        "bytes_unreadable": str(scan.bytes_unreadable),
        "chunks_lost": str(scan.bad_chunks),
    }
    for topic, n in kept_messages.items():
        summary[f"messages_{topic_key(topic)}"] = str(n)
    for topic, n in rows.items():
        summary[f"rows_{topic_key(topic)}"] = str(n)
    if has_scene:
        summary[f"rows_{topic_key(SCENE_TOPIC)}"] = str(rows["/traffic"])
    if has_road:  # one entity per message
        summary[f"rows_{topic_key(ROAD_TOPIC)}"] = str(kept_messages[ROAD_TOPIC])
    for topic, n in lost.items():
        if n is not None:
            summary[f"messages_lost_{topic_key(topic)}"] = str(n)
    if episodes_lost is not None:
        summary["episodes_lost"] = str(episodes_lost)
    tmp = out.with_name(out.name + ".recovering")
    try:
        foxglove = [t for t, on in ((SCENE_TOPIC, has_scene), (ROAD_TOPIC, has_road)) if on]
        _write(tmp, scan, foxglove, dict(sorted(summary.items())))
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    lanes = lane_change_counts(episodes)
    stats = {
        "vehicle_steps": rows["/traffic"],
        "agent_rows": rows["/agents"],
        "lane_changes": {k: v for k, v in lanes.items() if k != "partial"},
        "lane_changes_total": sum(v for k, v in lanes.items() if k != "partial"),
        "returns": int(np.count_nonzero((episodes["kind"] == 1) & ~episodes["partial"])),
        "partial_lane_changes": lanes["partial"],
    }
    counts = {
        "steps": steps,
        "episodes": int(summary["episodes"]),
        "messages": {t: kept_messages[t] for t in TOPICS},
        "rows": rows,
        "stats": stats,
        "partial_episodes": partial,
    }
    report = ShardRecovery(
        source=scan.path,
        path=out,
        kept_messages=kept_messages,
        lost_messages=lost,
        steps=steps,
        episodes_kept=n_episodes - len(partial),
        partial_episodes=partial,
        episodes_lost=episodes_lost,
        bytes_unreadable=scan.bytes_unreadable,
        chunks_kept=len(scan.chunks),
        chunks_lost=scan.bad_chunks,
        action="written",
    )
    return report, counts


def _write(path: Path, scan: Salvage, foxglove: list[str], summary: dict[str, str]) -> None:
    """Write the salvaged messages; ``foxglove``: the Foxglove topics to keep (``/scene``, then
    ``/road``: a prefix of the writer's order, so the channel ids stay the writer's)."""
    assert scan.metadata is not None
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=1 << 30, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"lcpipe {lcpipe.__version__}")
        for spec in MESSAGES:
            schema_id = writer.register_schema(
                name=spec.full_name, encoding="protobuf", data=schema_data(spec.topic)
            )
            writer.register_channel(
                topic=spec.topic, message_encoding="protobuf", schema_id=schema_id
            )
        if foxglove:
            schema_id = writer.register_schema(
                name=SCENE_SCHEMA_NAME, encoding="protobuf", data=scene_schema_data()
            )
            for topic in foxglove:
                channel_id = writer.register_channel(
                    topic=topic, message_encoding="protobuf", schema_id=schema_id
                )
                assert channel_id == CHANNEL_IDS[topic]
        writer.add_metadata(SHARD_METADATA, dict(sorted(scan.metadata.items())))
        known = {CHANNEL_IDS[t] for t in (*TOPICS, *foxglove)}
        for messages in scan.chunks:
            for channel_id, log_time, publish_time, data in messages:
                if channel_id in known:
                    writer.add_message(channel_id, log_time, data, publish_time)
            _end_chunk(writer)
        writer.add_metadata(SUMMARY_METADATA, summary)
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())


# -----------------------------------------------------------------------------------------------
# Datasets
# -----------------------------------------------------------------------------------------------


def _dataset_of(shard: Path) -> Path | None:
    """The dataset folder a shard file lies in (``<dataset>/shards/<file>``), if any."""
    folder = shard.resolve().parent.parent
    if shard.resolve().parent.name == SHARDS_DIR and (folder / MANIFEST_NAME).is_file():
        return folder
    return None


def _needs_recovery(folder: Path, entry: ShardEntry) -> bool:
    file = folder / entry.file
    if not file.exists():
        return False  # nothing to recover from; verify reports it missing
    if entry.recovered:
        return sha256_file(file) != entry.sha256
    return file.stat().st_size != entry.size_bytes or sha256_file(file) != entry.sha256


def _leftovers(folder: Path, manifest: Manifest) -> Iterator[Path]:
    """Unlisted ``*.incomplete.mcap`` files in the dataset's shards folder."""
    listed = {Path(s.file).name for s in manifest.shards}
    for p in sorted((folder / SHARDS_DIR).glob("*.incomplete.mcap")):
        if _target_name(p) not in listed:
            yield p


def recover(
    path: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str] | None = None,
    keep_original: bool = True,
) -> list[ShardRecovery]:
    """Recover a dataset (every listed shard whose bytes no longer match the manifest, and every
    unlisted ``*.incomplete.mcap``), or one shard file.

    A shard inside a dataset (``<dataset>/shards/<file>``) is rewritten under its final name and
    recorded in the manifest; a shard elsewhere is written to ``out`` (default
    ``<stem>.recovered.mcap`` beside it). ``keep_original`` keeps each damaged file as
    ``<name>.orig``. Returns one report per shard looked at.
    """
    target = Path(path)
    if not target.exists():
        raise DatasetError(f"{target}: no such dataset or shard")
    if target.is_dir():
        if out is not None:
            raise DatasetError(f"{target}: --out is for a single shard file, not a dataset")
        return _recover_dataset(target, keep_original)
    folder = _dataset_of(target)
    if folder is None:
        dest = Path(out) if out is not None else target.with_name(target.stem + ".recovered.mcap")
        if dest.resolve() == target.resolve():
            raise DatasetError(f"{target}: --out must differ from the damaged file")
        report, _ = rewrite(salvage(target), dest)
        return [report]
    if out is not None:
        raise DatasetError(f"{target}: a shard of the dataset {folder} is recovered in place")
    manifest = load_manifest(folder)
    name = _target_name(target)
    entry = next((s for s in manifest.shards if Path(s.file).name == name), None)
    if target.name != name:  # a leftover (*.incomplete.mcap, *.tmp, *.orig)
        if entry is not None:
            raise DatasetError(
                f"{target}: the manifest already lists {entry.file} (a re-run finished it); "
                "delete the leftover if it is not needed"
            )
    elif entry is not None and not _needs_recovery(folder, entry):
        return [_intact(folder, entry)]
    return [_recover_one(folder, manifest, target, entry, keep_original)]


def _intact(folder: Path, entry: ShardEntry) -> ShardRecovery:
    path = folder / entry.file
    return ShardRecovery(
        source=path,
        path=path,
        kept_messages=dict(entry.messages),
        lost_messages=dict.fromkeys(entry.messages, 0),
        steps=entry.steps,
        episodes_kept=entry.episodes - len(entry.partial_episodes),
        partial_episodes=list(entry.partial_episodes),
        episodes_lost=0,
        bytes_unreadable=0,
        chunks_kept=0,
        chunks_lost=0,
        action="intact",
        entry=entry,
    )


def _recover_dataset(folder: Path, keep_original: bool) -> list[ShardRecovery]:
    manifest = load_manifest(folder)
    reports: list[ShardRecovery] = []
    for entry in manifest.shards:
        if _needs_recovery(folder, entry):
            reports.append(
                _recover_one(folder, manifest, folder / entry.file, entry, keep_original)
            )
    for leftover in _leftovers(folder, manifest):
        reports.append(_recover_one(folder, load_manifest(folder), leftover, None, keep_original))
    return reports


def _recover_one(
    folder: Path, manifest: Manifest, damaged: Path, entry: ShardEntry | None, keep_original: bool
) -> ShardRecovery:
    scan = salvage(damaged)
    meta = scan.metadata or {}
    final = folder / SHARDS_DIR / _target_name(damaged)
    rel = f"{SHARDS_DIR}/{final.name}"
    if entry is None:
        try:
            shard_index = int(meta["shard_index"])
            seed = int(meta["seed"])
        except (KeyError, ValueError):
            raise DataFormatError(
                f"{damaged}: its {SHARD_METADATA} record has no shard_index/seed; cannot add it"
            ) from None
        clash = [s.file for s in manifest.shards if s.shard_index == shard_index]
        if clash:
            raise DatasetError(
                f"{damaged}: shard index {shard_index} is already recorded as {clash[0]} "
                "(a re-run finished it?); delete the leftover file if it is not needed"
            )
    else:
        shard_index, seed = entry.shard_index, entry.seed
    shard_hash = meta.get("config_hash")
    expected = manifest.shard_config_hash(entry) if entry else manifest.config_hash
    if shard_hash != expected and shard_hash not in manifest.configs:
        raise DatasetError(
            f"{damaged}: config_hash {shard_hash!r} differs from the dataset's {expected!r}: "
            "not this dataset's shard"
        )
    original = dict(entry.messages) if entry else None
    new = final.with_name(final.name + ".new")
    report, counts = rewrite(
        scan, new, original=original, original_episodes=entry.episodes if entry else None
    )
    if keep_original:
        backup = damaged.with_name(damaged.name + ".orig") if damaged.suffix != ".orig" else damaged
        if damaged != backup:
            os.replace(damaged, backup)
    elif damaged != final and damaged.exists():
        damaged.unlink()
    os.replace(new, final)
    split_index = None
    own = meta.get("shard_index")
    if own is not None and own.isdigit() and int(own) != shard_index:
        split_index = int(own)
    base = dataclasses.asdict(entry) if entry else {}
    recovered = ShardEntry(
        file=rel,
        shard_index=shard_index,
        seed=seed,
        size_bytes=final.stat().st_size,
        sha256=sha256_file(final),
        steps=counts["steps"],
        episodes=counts["episodes"],
        messages=counts["messages"],
        rows=counts["rows"],
        stats=counts["stats"],
        config_hash=base.get("config_hash"),
        split_index=base.get("split_index", split_index),
        source=base.get("source"),
        recovered=True,
        partial_episodes=counts["partial_episodes"],
    )

    def change(current: Manifest) -> Manifest:
        others = [s for s in current.shards if s.file != rel]
        if any(s.shard_index == shard_index for s in others):
            raise DatasetError(f"{folder}: shard index {shard_index} was recorded meanwhile")
        return with_shards(current, [*others, recovered])

    update_manifest(folder, change)
    report.action = "rewritten" if entry is not None else "added"
    report.path = final
    report.entry = recovered
    return report


__all__ = ["Salvage", "ShardRecovery", "recover", "rewrite", "salvage"]
