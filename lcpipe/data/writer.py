"""``ShardWriter``: one MCAP shard file, one message per step per topic.

Layout written by the stock ``mcap.writer.Writer`` (zstd chunks, chunk/message indexes,
statistics, summary with repeated schemas and channels):

1. header (library ``lcpipe <version>``),
2. metadata record ``lcpipe.shard`` (format version, lcpipe version, resolved config JSON and its
   hash, seed, shard index, behaviour policy, … — whatever the caller adds), written before any
   chunk so a truncated file still describes itself,
3. chunks holding the step messages (the first one also the schema and channel records: channel
   ids 1 ``/traffic``, 2 ``/agents``, 3 ``/events``, and if enabled 4 ``/scene`` and 5 ``/road``,
   whose one message comes at the first step). Topics are grouped into separate chunks —
   ``/traffic``; ``/agents`` with ``/events``; ``/scene`` with ``/road`` — so a reader of the
   agents decompresses no traffic. Steps are buffered until one group holds ``chunk_size``
   bytes, then every group is written as its own chunk(s) covering the same steps: a killed
   writer loses at most the steps of that buffer, on every topic alike. (Chunks of different
   groups overlap in time; MCAP readers merge them by the message index.)
4. metadata record ``lcpipe.shard_summary`` (steps, messages and rows per topic, episodes,
   ``complete``), then the summary section and footer.

The file is written to ``<name>.tmp`` and renamed to its final name only when the ``with`` block
exits cleanly. On an exception the temporary file is still finished (a valid MCAP whose summary
says ``complete=false``), renamed to ``<stem>.incomplete.mcap``, and the exception re-raised.
Nothing depends on the wall clock: the same inputs give byte-identical files.
"""

from __future__ import annotations

import collections
import os
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

import lcpipe

from .encode import coerce_columns, encode_coerced
from .foxglove import SCENE_SCHEMA_NAME, SceneEncoder, SceneOptions, scene_schema_data
from .schemas import FORMAT_VERSION, MESSAGES, TOPICS, schema_data

SHARD_METADATA = "lcpipe.shard"
SUMMARY_METADATA = "lcpipe.shard_summary"
SCENE_TOPIC = "/scene"
#: One ``foxglove.SceneUpdate`` of the lane lines, at the first step (not a step topic).
ROAD_TOPIC = "/road"
#: The optional Foxglove topics, in registration order.
FOXGLOVE_TOPICS = (SCENE_TOPIC, ROAD_TOPIC)
#: Channel ids by topic: the writer registers channels in this order, and a reader recovering a
#: shard whose first chunk (holding the channel records) is lost falls back on it.
CHANNEL_IDS: dict[str, int] = {
    **{m.topic: i + 1 for i, m in enumerate(MESSAGES)},
    SCENE_TOPIC: 4,
    ROAD_TOPIC: 5,
}


#: Topics sharing chunks. Each group gets chunks of its own.
CHUNK_GROUPS: tuple[tuple[str, ...], ...] = (
    ("/traffic",),
    ("/agents", "/events"),
    FOXGLOVE_TOPICS,
)


def topic_key(topic: str) -> str:
    """Suffix of a topic in summary keys: ``/agents`` → ``agents`` (``messages_agents``)."""
    return topic.strip("/").replace("/", "_")


def temp_path(path: Path) -> Path:
    """Where a shard is written until it is finished: ``<name>.tmp``."""
    return path.with_name(path.name + ".tmp")


def incomplete_path(path: Path) -> Path:
    """Where a shard whose writer failed ends up: ``<stem>.incomplete.mcap``."""
    return path.with_name(path.stem + ".incomplete.mcap")


class ShardWriter:
    """Context manager writing one shard; see the module docstring for the layout.

    ``metadata`` goes into the ``lcpipe.shard`` record (string values only; keys sorted so the
    bytes do not depend on insertion order). ``format_version`` and ``lcpipe_version`` are filled
    in when absent. ``foxglove`` (a :class:`~lcpipe.data.foxglove.SceneOptions`, or ``True`` for
    its defaults) adds two ``foxglove.SceneUpdate`` topics: ``/scene``, a cube per vehicle from
    ``/traffic`` at every step (~µs per vehicle, so leave it off for bulk data collection), and
    ``/road``, one message of the lane lines at the first step.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, str],
        chunk_size: int = 1 << 20,
        *,
        foxglove: SceneOptions | bool | None = None,
    ) -> None:
        self.path = Path(path)
        meta = dict(metadata)
        for key, value in meta.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(
                    f"shard metadata {key!r}: keys and values must be str, got {value!r}"
                )
        meta.setdefault("format_version", str(FORMAT_VERSION))
        meta.setdefault("lcpipe_version", lcpipe.__version__)
        if meta["format_version"] != str(FORMAT_VERSION):
            raise ValueError(
                f"shard metadata format_version={meta['format_version']!r}: this lcpipe writes "
                f"format version {FORMAT_VERSION} only"
            )
        self.metadata: dict[str, str] = dict(sorted(meta.items()))
        self.chunk_size = int(chunk_size)
        if foxglove is True:
            foxglove = SceneOptions()
        self.scene_options: SceneOptions | None = foxglove or None
        self.foxglove = self.scene_options is not None
        self.steps = 0
        self.messages: dict[str, int] = {m.topic: 0 for m in MESSAGES}
        self.rows: dict[str, int] = {m.topic: 0 for m in MESSAGES}
        self.episodes = 0
        self.episodes_finished = 0
        if self.foxglove:
            for topic in FOXGLOVE_TOPICS:
                self.messages[topic] = 0
                self.rows[topic] = 0
        groups = CHUNK_GROUPS if self.foxglove else CHUNK_GROUPS[:2]
        self._groups: tuple[tuple[str, ...], ...] = groups
        self._group_of = {t: g for g, topics in enumerate(self._groups) for t in topics}
        # per chunk group: (channel id, log time, data, topic, rows, episodes started, finished)
        self._pending: list[collections.deque[tuple[int, int, bytes, str, int, int, int]]] = [
            collections.deque() for _ in self._groups
        ]
        self._pending_bytes = [0 for _ in self._groups]
        self._writer: Writer | None = None
        self._stream: Any = None
        self._channels: dict[str, int] = {}
        self._last_log_time = -1
        self._scene: SceneEncoder | None = None

    # -- lifecycle -----------------------------------------------------------------------------

    def __enter__(self) -> ShardWriter:
        if self._writer is not None:
            raise RuntimeError(f"{self.path}: ShardWriter entered twice")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(temp_path(self.path), "wb")  # closed in __exit__
        writer = Writer(self._stream, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"lcpipe {lcpipe.__version__}")
        for spec in MESSAGES:
            schema_id = writer.register_schema(
                name=spec.full_name, encoding="protobuf", data=schema_data(spec.topic)
            )
            self._channels[spec.topic] = writer.register_channel(
                topic=spec.topic, message_encoding="protobuf", schema_id=schema_id
            )
        if self.scene_options is not None:
            schema_id = writer.register_schema(
                name=SCENE_SCHEMA_NAME, encoding="protobuf", data=scene_schema_data()
            )
            for topic in FOXGLOVE_TOPICS:  # one schema for both
                self._channels[topic] = writer.register_channel(
                    topic=topic, message_encoding="protobuf", schema_id=schema_id
                )
            self._scene = SceneEncoder(self.scene_options)
        assert all(self._channels[t] == CHANNEL_IDS[t] for t in self._channels)
        writer.add_metadata(SHARD_METADATA, self.metadata)
        self._writer = writer
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        complete = exc_type is None
        try:
            self._write_pending(writer)
            writer.add_metadata(SUMMARY_METADATA, self.summary(complete))
            writer.finish()
        except BaseException:
            self._stream.close()
            if complete:
                os.replace(temp_path(self.path), incomplete_path(self.path))
                raise
            # finishing failed while handling another error: leave what there is and re-raise
            # the original one
        else:
            self._stream.close()
        if complete:
            os.replace(temp_path(self.path), self.path)
            stale = incomplete_path(self.path)
            if stale.exists():
                stale.unlink()
        elif temp_path(self.path).exists():
            os.replace(temp_path(self.path), incomplete_path(self.path))

    def summary(self, complete: bool) -> dict[str, str]:
        """The ``lcpipe.shard_summary`` record of what has been handed to the MCAP writer
        (``steps``: steps whose message is written on every step topic; ``/scene`` and ``/road``
        count entities as rows)."""
        steps = min(self.messages[m.topic] for m in MESSAGES)
        out = {"complete": "true" if complete else "false", "steps": str(steps)}
        out["episodes"] = str(self.episodes)
        out["episodes_finished"] = str(self.episodes_finished)
        for topic, n in self.messages.items():
            out[f"messages_{topic_key(topic)}"] = str(n)
        for topic, n in self.rows.items():
            out[f"rows_{topic_key(topic)}"] = str(n)
        return out

    # -- writing -------------------------------------------------------------------------------

    def write_step(
        self,
        step: int,
        time_s: float,
        traffic: Mapping[str, np.ndarray],
        agents: Mapping[str, np.ndarray],
        events: Mapping[str, np.ndarray],
    ) -> None:
        """Write one step: a message on each topic, all at ``log_time = round(time_s·1e9)`` ns.

        Each mapping holds every repeated field of its topic as a 1-d array of equal length (an
        empty mapping is zero rows). Times must be non-decreasing across steps.
        """
        writer = self._writer
        if writer is None:
            raise RuntimeError(f"{self.path}: write_step outside the ShardWriter's with block")
        log_time = round(float(time_s) * 1e9)
        if log_time < 0:
            raise ValueError(f"{self.path}: step {step}: time_s={time_s} is negative")
        if log_time < self._last_log_time:
            raise ValueError(
                f"{self.path}: step {step}: time_s={time_s} goes back in time "
                f"(previous {self._last_log_time / 1e9} s)"
            )
        if step < 0:
            raise ValueError(f"{self.path}: step={step} is negative")
        encoded = []
        for spec, arrays in zip(MESSAGES, (traffic, agents, events), strict=True):
            n, cols = coerce_columns(spec, arrays)
            encoded.append((spec.topic, n, cols, encode_coerced(spec, step, time_s, n, cols)))
        if self._scene is not None:
            if self.steps == 0:
                encoded.append((ROAD_TOPIC, 1, {}, self._scene.encode_road(log_time)))
            scene = self._scene.encode(log_time, encoded[0][2])
            encoded.append((SCENE_TOPIC, encoded[0][1], {}, scene))
        for topic, n, cols, data in encoded:
            started = finished = 0
            if topic == "/agents" and n:
                started = int(np.count_nonzero(cols["step_index"] == 0))
                finished = int(np.count_nonzero(cols["final"]))
            g = self._group_of[topic]
            entry = (self._channels[topic], log_time, data, topic, n, started, finished)
            self._pending[g].append(entry)
            self._pending_bytes[g] += len(data) + 31  # message record header
        self._last_log_time = log_time
        self.steps += 1
        if max(self._pending_bytes) >= self.chunk_size:
            self._write_pending(writer)

    def _write_pending(self, writer: Writer) -> None:
        """Write the buffered steps: each chunk group as its own chunk(s), in group order."""
        for g, pending in enumerate(self._pending):
            while pending:  # popped one by one: an interrupt never writes a message twice
                channel_id, log_time, data, topic, n, started, finished = pending.popleft()
                writer.add_message(channel_id, log_time, data, log_time)
                self.messages[topic] += 1
                self.rows[topic] += n
                self.episodes += started
                self.episodes_finished += finished
            self._pending_bytes[g] = 0
            _end_chunk(writer)


def _end_chunk(writer: Writer) -> None:
    """Finish the chunk in progress (no-op when it holds no message)."""
    if hasattr(writer, "flush"):  # mcap >= 1.3
        writer.flush()
    else:
        writer._Writer__finalize_chunk()  # type: ignore[attr-defined]


__all__ = [
    "CHANNEL_IDS",
    "CHUNK_GROUPS",
    "FOXGLOVE_TOPICS",
    "ROAD_TOPIC",
    "SCENE_TOPIC",
    "SHARD_METADATA",
    "SUMMARY_METADATA",
    "TOPICS",
    "ShardWriter",
    "incomplete_path",
    "temp_path",
    "topic_key",
]
