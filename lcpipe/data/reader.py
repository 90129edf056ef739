"""Fast shard reader: MCAP records parsed by hand, packed fields gathered with numpy.

:func:`read_shard` returns every requested topic as columns (one numpy array per repeated field,
concatenated over all messages in log order, plus per-row ``step`` and ``time_s`` broadcast from
the message scalars).

Two paths:

* **Indexed** (the file has a valid footer and summary, CRC-checked): walk the chunk index,
  read and decompress only the chunks that hold a requested channel, check each chunk's CRC.
* **Recovery** (no footer — a killed writer — or a corrupt summary): a linear scan from the start
  recovering every message of every complete chunk whose CRC holds. A record whose header makes no
  sense (a flipped bit in a length) is skipped by searching for the next chunk header.

Messages: MCAP records are parsed here (``opcode u8, length u64, body``); each step message is
split into its fields' packed payloads by a twin protobuf class whose repeated fields are declared
``bytes`` (the C parser does the tag walk; a Python walker takes over for anything it does not
account for exactly), and every field's payloads, joined over all messages, are decoded at once
by the numpy decoder (``np.frombuffer`` for fixed-width fields, vectorized varints).

Neither path raises on a truncated or corrupt shard: lost chunks are skipped, ``recovered`` is set
and ``warning`` says how many messages per topic were recovered and how many bytes were
unreadable. :class:`~lcpipe.errors.DataFormatError` is raised only for a file that is not an
lcpipe shard at all, or one of an unknown format version.

MCAP record layout (https://mcap.dev/spec): ``opcode u8, length u64, body``, little-endian;
strings are ``u32 length + UTF-8``; maps are ``u32 byte length + entries``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import logging
import mmap
import operator
import os
import struct
import zlib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message, message_factory

from lcpipe.errors import DataFormatError

from .encode import decode_column, varint_bytes
from .schemas import FORMAT_VERSION, TOPICS, FieldSpec, MessageSpec, empty_columns
from .writer import CHANNEL_IDS, SHARD_METADATA, SUMMARY_METADATA

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F
_KNOWN_OPCODES = frozenset(range(0x01, 0x10))
_FOOTER_SIZE = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
_ZSTD_SIGNATURE = b"\x04\x00\x00\x00zstd"  # compression string of a zstd chunk
_ZSTD_SIGNATURE_OFFSET = 9 + 8 + 8 + 8 + 4  # from the chunk record's opcode

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")
_RECORD_HEADER = struct.Struct("<BQ")
_CHUNK_HEADER = struct.Struct("<QQQI")
_MESSAGE_HEADER = struct.Struct("<HIQQ")


@dataclasses.dataclass
class ShardData:
    """What :func:`read_shard` found in one shard file."""

    path: Path
    #: topic → column name → array (repeated fields plus per-row ``step`` and ``time_s``).
    columns: dict[str, dict[str, np.ndarray]]
    #: the ``lcpipe.shard`` metadata record ({} if it could not be recovered).
    metadata: dict[str, str]
    #: the ``lcpipe.shard_summary`` record, or None if the file has none (killed writer).
    summary: dict[str, str] | None
    #: the writer finished cleanly and every chunk read was intact.
    complete: bool
    #: messages decoded per requested topic.
    messages_read: dict[str, int]
    #: the file was truncated or corrupt and what could be read was recovered.
    recovered: bool
    #: one line naming the file, what was recovered and what was lost; None if nothing was lost.
    warning: str | None
    #: bytes that could not be read (failed chunks, truncated tail).
    bytes_unreadable: int = 0
    #: messages found per topic in the chunks read (all topics, decoded or not).
    messages_found: dict[str, int] = dataclasses.field(default_factory=dict)
    #: chunks skipped because they failed their CRC or could not be decompressed.
    bad_chunks: int = 0


# -----------------------------------------------------------------------------------------------
# Message decoding: walk the tags of each message, gather each field's payloads, decode at once
# -----------------------------------------------------------------------------------------------


class _MalformedError(Exception):
    """A record or message that does not parse (turned into DataFormatError with the path)."""


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise _MalformedError("varint longer than 10 bytes")


_VARINT_LIMITS = np.array([1 << (7 * k) for k in range(1, 10)], dtype=np.uint64)


def _varint_len(values: np.ndarray) -> np.ndarray:
    """Encoded size in bytes of each non-negative value as a varint."""
    return 1 + np.searchsorted(_VARINT_LIMITS, values.astype(np.uint64), side="right")


@functools.cache
def _raw_class(spec: MessageSpec) -> Any:
    """A twin of ``spec``'s message with every packed field declared ``bytes``.

    A packed repeated field is on the wire exactly a length-delimited field, so protobuf's C
    parser (upb) splits a step message into its fields' raw payloads, which the numpy decoder
    then decodes. (The Python walker :meth:`_TopicColumns._walk` does the same, slower; it takes
    over for any message whose bytes the twin does not account for exactly.)
    """
    fdp = descriptor_pb2.FieldDescriptorProto
    fd = descriptor_pb2.FileDescriptorProto(
        name=f"lcpipe_raw/{spec.name}.proto", package="lcpipe_raw", syntax="proto3"
    )
    md = fd.message_type.add(name=spec.name)
    for f in spec.fields:
        md.field.add(
            name=f.name,
            number=f.number,
            type=fdp.TYPE_BYTES if f.repeated else f.type.descriptor_type,  # type: ignore[arg-type]
            label=fdp.LABEL_OPTIONAL,
        )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(f"lcpipe_raw.{spec.name}"))


class _TopicColumns:
    """Gathers the packed payloads of one topic's messages; :meth:`finish` decodes them.

    Per chunk (:meth:`add_chunk`) each message is split into its fields' payloads — by the
    ``bytes`` twin class (C speed) or by the Python walker — and each field's payloads are
    joined into one buffer per chunk, with their byte lengths per message.
    """

    def __init__(self, spec: MessageSpec) -> None:
        self.spec = spec
        self.cols = spec.columns
        self.by_tag = {(f.number << 3) | 2: i for i, f in enumerate(self.cols)}
        self.raw = _raw_class(spec)
        self.get_payloads = operator.attrgetter(*spec.column_names)
        self.tag_lens = np.array([[len(varint_bytes((f.number << 3) | 2))] for f in self.cols])
        self.pieces: list[list[Any]] = [[] for _ in self.cols]
        self.lengths: list[list[np.ndarray]] = [[] for _ in self.cols]
        self.steps: list[np.ndarray] = []
        self.times: list[np.ndarray] = []
        self.messages = 0

    def add_chunk(self, records: bytes, starts: list[int], ends: list[int]) -> None:
        """Add the messages ``records[starts[k]:ends[k]]`` (message data) of one chunk.

        Each message is split by the ``bytes`` twin; a message whose size the split does not
        account for exactly (unknown fields, a field split in two, unpacked encoding, or bytes
        the twin cannot parse) is walked in Python instead, which skips unknown fields and
        raises on anything malformed.
        """
        view = memoryview(records)
        raw = self.raw
        get_payloads = self.get_payloads
        empty = (b"",) * len(self.cols)
        rows: list[tuple[Any, ...]] = []
        steps: list[int] = []
        times: list[float] = []
        failed: list[int] = []
        for k, (pos, end) in enumerate(zip(starts, ends, strict=True)):
            try:
                m = raw.FromString(view[pos:end])
            except message.DecodeError:
                failed.append(k)
                rows.append(empty)
                steps.append(0)
                times.append(0.0)
                continue
            rows.append(get_payloads(m))
            steps.append(m.step)
            times.append(m.time_s)
        step_arr = np.asarray(steps, dtype=np.uint64)
        time_arr = np.asarray(times, dtype=np.float64)
        lengths = self._lengths(rows)
        fields = np.where(lengths > 0, self.tag_lens + _varint_len(lengths) + lengths, 0)
        size = fields.sum(axis=0)
        size += np.where(step_arr != 0, 1 + _varint_len(step_arr), 0)
        size += np.where(time_arr.view(np.uint64) != 0, 9, 0)
        redo = set(failed) | set(np.flatnonzero(size != np.subtract(ends, starts)).tolist())
        for k in sorted(redo):
            step, time_s, p_starts, p_stops = self._walk(records, starts[k], ends[k])
            spans = zip(p_starts, p_stops, strict=True)
            rows[k] = tuple(view[a:z] if z >= 0 else b"" for a, z in spans)
            step_arr[k] = step
            time_arr[k] = time_s
        if redo:
            lengths = self._lengths(rows)
        for i, column in enumerate(zip(*rows, strict=True)):
            self.lengths[i].append(lengths[i])
            self.pieces[i].append(b"".join(column))
        self.steps.append(step_arr)
        self.times.append(time_arr)
        self.messages += len(rows)

    def _lengths(self, rows: list[tuple[Any, ...]]) -> np.ndarray:
        """Payload byte lengths, (fields, messages)."""
        flat = itertools.chain.from_iterable(map(len, c) for c in zip(*rows, strict=True))
        n = len(rows) * len(self.cols)
        return np.fromiter(flat, np.int64, count=n).reshape(len(self.cols), len(rows))

    def _walk(self, buf: bytes, pos: int, end: int) -> tuple[int, float, list[int], list[int]]:
        """Walk one message ``buf[pos:end]`` in Python (tags and lengths of 1-2 bytes inlined):
        (step, time_s, payload starts, payload stops; stop −1 where a field is absent)."""
        by_tag = self.by_tag
        n_cols = len(self.cols)
        starts = [0] * n_cols
        stops = [-1] * n_cols
        step = 0
        time_s = 0.0
        while pos < end:
            tag = buf[pos]
            pos += 1
            if tag >= 0x80:
                b = buf[pos]
                if b < 0x80:
                    tag = (tag & 0x7F) | (b << 7)
                    pos += 1
                else:
                    tag, pos = _varint(buf, pos - 1)
            wire = tag & 7
            if wire == 2:
                length = buf[pos]
                pos += 1
                if length >= 0x80:
                    b = buf[pos]
                    if b < 0x80:
                        length = (length & 0x7F) | (b << 7)
                        pos += 1
                    else:
                        length, pos = _varint(buf, pos - 1)
                stop = pos + length
                if stop > end:
                    raise _MalformedError("field runs past the end of its message")
                i = by_tag.get(tag)
                if i is not None:
                    if stops[i] >= 0:
                        raise _MalformedError(f"field {self.cols[i].name} occurs twice")
                    starts[i] = pos
                    stops[i] = stop
                pos = stop
            elif wire == 1:
                if tag == 0x11:  # field 2, time_s
                    time_s = _F64.unpack_from(buf, pos)[0]
                pos += 8
            elif wire == 0:
                value, pos = _varint(buf, pos)
                if tag == 0x08:  # field 1, step
                    step = value
                elif (tag | 2) in by_tag:
                    name = self.cols[by_tag[tag | 2]].name
                    raise _MalformedError(f"field {name} is not packed")
            elif wire == 5:
                pos += 4
            else:
                raise _MalformedError(f"unsupported wire type {wire}")
        if pos != end:
            raise _MalformedError("message ends inside a field")
        return step, time_s, starts, stops

    @staticmethod
    def _count_cost(f: FieldSpec) -> int:
        return 0 if f.type.wire_type != 0 else 1 if f.proto_type == "bool" else 2

    @staticmethod
    def _counts(f: FieldSpec, payload: bytearray, column: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Rows per message of field ``f`` from its per-message payload byte lengths ``n``."""
        if f.type.wire_type != 0:
            return n // f.dtype.itemsize
        if len(payload) == column.size:  # every varint one byte
            return n
        term = np.concatenate(([0], np.cumsum(np.frombuffer(payload, np.uint8) < 0x80)))
        offsets = np.concatenate(([0], np.cumsum(n)))
        return term[offsets[1:]] - term[offsets[:-1]]

    def finish(self) -> dict[str, np.ndarray]:
        """Decode every field over all messages; check each message's fields have equal rows."""
        if self.messages == 0:
            return empty_columns(self.spec)
        out: dict[str, np.ndarray] = {}
        counts_ref: np.ndarray | None = None
        ref_name = ""
        # Row counts per message come from a fixed-width field (byte length / item size) or a
        # one-byte varint field (bool) where there is one; other varint fields are checked on
        # their total only.
        order = sorted(range(len(self.cols)), key=lambda i: self._count_cost(self.cols[i]))
        for i in order:
            f = self.cols[i]
            payload = bytearray().join(self.pieces[i])
            lengths = np.concatenate(self.lengths[i])
            column = decode_column(f, payload)
            if counts_ref is None:
                counts_ref = self._counts(f, payload, column, lengths)
                ref_name = f.name
                total = int(counts_ref.sum())
            elif f.type.wire_type != 0 or len(payload) == column.size:
                counts = lengths // f.dtype.itemsize if f.type.wire_type != 0 else lengths
                if not np.array_equal(counts, counts_ref):
                    bad = int(np.flatnonzero(counts != counts_ref)[0])
                    raise DataFormatError(
                        f"{self.spec.topic} message {bad}: field {f.name} has {counts[bad]} "
                        f"rows but {ref_name} has {counts_ref[bad]}"
                    )
            elif column.size != total:
                raise DataFormatError(
                    f"{self.spec.topic}: field {f.name} has {column.size} rows in all, "
                    f"{ref_name} has {total}"
                )
            out[f.name] = column
        assert counts_ref is not None
        out["step"] = np.repeat(np.concatenate(self.steps), counts_ref)
        out["time_s"] = np.repeat(np.concatenate(self.times), counts_ref)
        return {name: out[name] for name in (*self.spec.column_names, "step", "time_s")}


# -----------------------------------------------------------------------------------------------
# Record parsing
# -----------------------------------------------------------------------------------------------


def _string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise _MalformedError("string runs past its record")
    return bytes(buf[pos : pos + n]).decode(), pos + n


def _string_map(buf: bytes, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    out: dict[str, str] = {}
    while pos < stop:
        key, pos = _string(buf, pos)
        value, pos = _string(buf, pos)
        out[key] = value
    return out, pos


def _parse_metadata(body: bytes) -> tuple[str, dict[str, str]]:
    name, pos = _string(body, 0)
    data, _ = _string_map(body, pos)
    return name, data


def _parse_schema(body: bytes) -> tuple[int, str]:
    (schema_id,) = _U16.unpack_from(body, 0)
    name, _ = _string(body, 2)
    return schema_id, name


def _parse_channel(body: bytes) -> tuple[int, int, str]:
    channel_id, schema_id = struct.unpack_from("<HH", body, 0)
    topic, _ = _string(body, 4)
    return channel_id, schema_id, topic


@dataclasses.dataclass
class _ChunkRef:
    offset: int
    length: int
    channels: frozenset[int]


def _parse_chunk_index(body: bytes) -> _ChunkRef:
    offset, length = struct.unpack_from("<QQ", body, 16)
    (n,) = _U32.unpack_from(body, 32)
    channels = frozenset(_U16.unpack_from(body, 36 + k)[0] for k in range(0, n, 10))
    return _ChunkRef(offset, length, channels)


class _Reader:
    """State of one read: channel map, metadata, accumulators and what was lost."""

    def __init__(self, path: Path, buf: bytes, topics: Sequence[str]) -> None:
        self.path = path
        self.buf = buf
        self.size = len(buf)
        self.topics = tuple(topics)
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[int, str]] = {}  # id → (schema id, topic)
        self.topic_of: dict[int, str] = {}
        self.metadata: dict[str, str] | None = None
        self.summary: dict[str, str] | None = None
        self.acc = {t: _TopicColumns(TOPICS[t]) for t in self.topics}
        self.found: dict[str, int] = {}
        self.unreadable = 0
        self.bad_chunks = 0
        self.chunks_read = 0
        self.fallback_channels = False
        self.notes: list[str] = []
        self._dctx = zstandard.ZstdDecompressor()

    # -- records -------------------------------------------------------------------------------

    def on_metadata(self, body: bytes) -> None:
        name, data = _parse_metadata(body)
        if name == SHARD_METADATA:
            self.metadata = data
            self.check_version()
        elif name == SUMMARY_METADATA:
            self.summary = data

    def check_version(self) -> None:
        assert self.metadata is not None
        version = self.metadata.get("format_version")
        if version != str(FORMAT_VERSION):
            raise DataFormatError(
                f"{self.path}: shard format_version {version!r} is not the version this lcpipe "
                f"reads ({FORMAT_VERSION}); upgrade lcpipe (or convert the dataset) to read it"
            )

    def on_schema(self, body: bytes) -> None:
        schema_id, name = _parse_schema(body)
        self.schemas[schema_id] = name

    def on_channel(self, body: bytes) -> None:
        channel_id, schema_id, topic = _parse_channel(body)
        self.channels[channel_id] = (schema_id, topic)
        self.topic_of[channel_id] = topic
        spec = TOPICS.get(topic)
        if spec is not None and topic in self.acc:
            name = self.schemas.get(schema_id)
            if name is not None and name != spec.full_name:
                raise DataFormatError(
                    f"{self.path}: channel {topic} has schema {name!r}, expected {spec.full_name}"
                )

    def topic(self, channel_id: int) -> str | None:
        topic = self.topic_of.get(channel_id)
        if topic is None:
            # channel records live in the first chunk; if it was lost, use the writer's order
            for t, c in CHANNEL_IDS.items():
                if c == channel_id:
                    self.topic_of[channel_id] = t
                    self.fallback_channels = True
                    return t
        return topic

    # -- chunks --------------------------------------------------------------------------------

    def decompress_chunk(self, start: int, length: int) -> bytes | None:
        """The records of the chunk record at ``start`` (opcode included), or None if corrupt."""
        buf = self.buf
        if start + length > self.size or length < 9 + 28 + 4 + 8:
            return None
        opcode, body_len = _RECORD_HEADER.unpack_from(buf, start)
        if opcode != OP_CHUNK or body_len != length - 9:
            return None
        pos = start + 9
        _, _, usize, crc = _CHUNK_HEADER.unpack_from(buf, pos)
        pos += 28
        (clen,) = _U32.unpack_from(buf, pos)
        pos += 4
        if pos + clen + 8 > start + length:
            return None
        compression = bytes(buf[pos : pos + clen])
        pos += clen
        (rlen,) = _U64.unpack_from(buf, pos)
        pos += 8
        if pos + rlen != start + length:
            return None
        data = buf[pos : pos + rlen]
        try:
            if compression == b"zstd":
                records = self._dctx.decompress(data, max_output_size=usize)
            elif compression == b"":
                records = bytes(data)
            elif compression == b"lz4":
                import lz4.frame  # type: ignore[import-not-found]

                records = lz4.frame.decompress(data)
            else:
                return None
        except Exception:  # a corrupt frame: zstd/lz4 raise their own errors
            return None
        if len(records) != usize or (crc != 0 and zlib.crc32(records) != crc):
            return None
        return records

    def read_chunk(self, start: int, length: int) -> None:
        records = self.decompress_chunk(start, length)
        if records is None:
            self.bad_chunks += 1
            self.unreadable += length
            return
        self.chunks_read += 1
        try:
            self.parse_chunk_records(records)
        except (_MalformedError, struct.error, IndexError, UnicodeDecodeError) as exc:
            # the chunk passed its CRC, so the writer wrote it like this: a format violation
            raise DataFormatError(f"{self.path}: malformed chunk at offset {start}: {exc}") from exc

    def parse_chunk_records(self, records: bytes) -> None:
        pos = 0
        end = len(records)
        acc = self.acc
        found = self.found
        unpack_msg = _MESSAGE_HEADER.unpack_from
        unpack_rec = _RECORD_HEADER.unpack_from
        topic_of = self.topic_of
        spans: dict[str, tuple[list[int], list[int]]] = {t: ([], []) for t in acc}
        while pos < end:
            opcode, length = unpack_rec(records, pos)
            body = pos + 9
            stop = body + length
            if stop > end:
                raise _MalformedError("record runs past the end of its chunk")
            if opcode == OP_MESSAGE:
                channel_id = unpack_msg(records, body)[0]
                topic = topic_of.get(channel_id) or self.topic(channel_id)
                if topic is not None:
                    found[topic] = found.get(topic, 0) + 1
                    span = spans.get(topic)
                    if span is not None:
                        span[0].append(body + 22)
                        span[1].append(stop)
            elif opcode == OP_SCHEMA:
                self.on_schema(records[body:stop])
            elif opcode == OP_CHANNEL:
                self.on_channel(records[body:stop])
            pos = stop
        for topic, (starts, stops) in spans.items():
            if starts:
                acc[topic].add_chunk(records, starts, stops)

    # -- the two paths -------------------------------------------------------------------------

    def read_indexed(self) -> bool:
        """Read through the footer, summary and chunk index. False if they are not usable."""
        buf = self.buf
        if self.size < len(MAGIC) * 2 + _FOOTER_SIZE or buf[-8:] != MAGIC:
            return False
        footer = self.size - 8 - _FOOTER_SIZE
        opcode, length = _RECORD_HEADER.unpack_from(buf, footer)
        if opcode != OP_FOOTER or length != 20:
            return False
        summary_start, offsets_start, crc = struct.unpack_from("<QQI", buf, footer + 9)
        if summary_start == 0:
            self.notes.append("the file has no summary section")
            return False  # scan it
        if not len(MAGIC) <= summary_start <= footer:
            return False
        if crc != 0 and zlib.crc32(buf[summary_start : footer + 9 + 16]) != crc:
            self.notes.append("summary section failed its CRC")
            return False
        summary_end = offsets_start if offsets_start else footer
        chunks: list[_ChunkRef] = []
        metadata_offsets: list[tuple[int, int]] = []
        try:
            pos = summary_start
            while pos < summary_end:
                opcode, length = _RECORD_HEADER.unpack_from(buf, pos)
                body = buf[pos + 9 : pos + 9 + length]
                if opcode == OP_SCHEMA:
                    self.on_schema(body)
                elif opcode == OP_CHANNEL:
                    self.on_channel(body)
                elif opcode == OP_CHUNK_INDEX:
                    chunks.append(_parse_chunk_index(body))
                elif opcode == OP_METADATA_INDEX:
                    offset, mlen = struct.unpack_from("<QQ", body, 0)
                    metadata_offsets.append((offset, mlen))
                pos += 9 + length
            for offset, mlen in metadata_offsets:
                opcode, length = _RECORD_HEADER.unpack_from(buf, offset)
                if opcode != OP_METADATA or length + 9 != mlen:
                    raise _MalformedError("metadata index points at no metadata record")
                self.on_metadata(buf[offset + 9 : offset + mlen])
        except (_MalformedError, struct.error, IndexError, UnicodeDecodeError) as exc:
            self.notes.append(f"summary section unreadable ({exc})")
            return False
        if self.metadata is None:
            raise DataFormatError(
                f"{self.path}: MCAP file without an {SHARD_METADATA!r} metadata record; "
                "not an lcpipe shard"
            )
        wanted = {c for c, (_, t) in self.channels.items() if t in self.acc}
        for ref in sorted(chunks, key=lambda r: r.offset):
            if ref.channels and not ref.channels & wanted:
                continue
            self.read_chunk(ref.offset, ref.length)
        return True

    def read_linear(self) -> None:
        """Scan records in file order from the magic, recovering every intact chunk."""
        buf = self.buf
        size = self.size
        pos = len(MAGIC)
        while pos < size:
            if pos + 9 > size:
                self.unreadable += size - pos
                self.notes.append("file ends inside a record header")
                return
            opcode, length = _RECORD_HEADER.unpack_from(buf, pos)
            stop = pos + 9 + length
            if opcode not in _KNOWN_OPCODES or stop > size:
                nxt = self.resync(pos + 1)
                if nxt is None:
                    self.unreadable += size - pos
                    if opcode in _KNOWN_OPCODES:
                        self.notes.append("file ends inside a record")
                    else:
                        self.notes.append(f"unreadable bytes at offset {pos}")
                    return
                self.unreadable += nxt - pos
                self.notes.append(f"skipped {nxt - pos} unreadable bytes at offset {pos}")
                pos = nxt
                continue
            if opcode == OP_CHUNK:
                self.read_chunk(pos, 9 + length)
            elif opcode in (OP_FOOTER, OP_DATA_END):
                return
            else:
                body = buf[pos + 9 : stop]
                try:
                    if opcode == OP_METADATA:
                        self.on_metadata(body)
                    elif opcode == OP_SCHEMA:
                        self.on_schema(body)
                    elif opcode == OP_CHANNEL:
                        self.on_channel(body)
                    elif opcode == OP_MESSAGE:
                        self.parse_chunk_records(buf[pos:stop])
                except (_MalformedError, struct.error, IndexError, UnicodeDecodeError):
                    self.unreadable += 9 + length
                    self.notes.append(f"unreadable record at offset {pos}")
            pos = stop

    def resync(self, start: int) -> int | None:
        """Offset of the next plausible zstd chunk record at or after ``start``, or None."""
        buf = self.buf
        at = start + _ZSTD_SIGNATURE_OFFSET
        while True:
            hit = buf.find(_ZSTD_SIGNATURE, at)
            if hit < 0:
                return None
            cand = hit - _ZSTD_SIGNATURE_OFFSET
            if buf[cand] == OP_CHUNK:
                (length,) = _U64.unpack_from(buf, cand + 1)
                if cand + 9 + length <= self.size:
                    return cand
            at = hit + 1


def _is_magic_prefix(head: bytes) -> bool:
    return MAGIC.startswith(head)


def read_shard(path: str | os.PathLike[str], topics: Iterable[str] = ("/agents",)) -> ShardData:
    """Read the requested topics of one shard into numpy columns.

    Never raises on a truncated or corrupt shard (see the module docstring); raises
    :class:`~lcpipe.errors.DataFormatError` for a file that is not an lcpipe MCAP shard or has an
    unknown ``format_version``, and ``FileNotFoundError`` for a missing file.
    """
    path = Path(path)
    topics = tuple(dict.fromkeys(topics))
    for t in topics:
        if t not in TOPICS:
            raise ValueError(f"unknown topic {t!r} (readable topics: {', '.join(TOPICS)})")
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < len(MAGIC):
            head = f.read()
            if not _is_magic_prefix(head):
                raise DataFormatError(f"{path}: not an MCAP file (bad magic)")
            return _result(path, _Reader(path, b"", topics), indexed=False, truncated_at=size)
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            if mm[: len(MAGIC)] != MAGIC:
                raise DataFormatError(f"{path}: not an MCAP file (bad magic)")
            reader = _Reader(path, mm, topics)  # type: ignore[arg-type]
            indexed = reader.read_indexed()
            if not indexed:
                notes = reader.notes
                reader = _Reader(path, mm, topics)  # type: ignore[arg-type]
                reader.notes = notes
                reader.read_linear()
            result = _result(path, reader, indexed=indexed, truncated_at=None)
            reader.buf = b""
    return result


def _result(path: Path, reader: _Reader, *, indexed: bool, truncated_at: int | None) -> ShardData:
    try:
        columns = {t: reader.acc[t].finish() for t in reader.topics}
    except DataFormatError as exc:
        raise DataFormatError(f"{path}: {exc}") from exc
    messages_read = {t: reader.acc[t].messages for t in reader.topics}
    found = {t: reader.found.get(t, 0) for t in TOPICS} | {
        t: n for t, n in reader.found.items() if t not in TOPICS
    }
    lost = not indexed or reader.bad_chunks > 0
    summary_ok = reader.summary is not None and reader.summary.get("complete") == "true"
    complete = indexed and not lost and summary_ok
    warning = None
    if lost:
        if truncated_at is not None:
            why = f"truncated to {truncated_at} bytes"
        elif not indexed:
            why = "no valid footer (truncated or killed writer)"
        else:
            why = "corrupt"
        counts = ", ".join(f"{n} {t}" for t, n in found.items())
        extra = [f"{reader.bad_chunks} chunk(s) failed their CRC"] if reader.bad_chunks else []
        if reader.fallback_channels:
            extra.append("channel records lost, topics assumed from the writer's channel order")
        if reader.metadata is None:
            extra.append(f"no {SHARD_METADATA} metadata recovered (format version unchecked)")
        extra += reader.notes
        warning = (
            f"{path}: {why}; recovered {counts} messages from {reader.chunks_read} intact "
            f"chunk(s); {reader.unreadable} bytes unreadable"
            + (f" ({'; '.join(extra)})" if extra else "")
        )
        log.warning(warning)
    elif reader.summary is not None and reader.summary.get("recovered") == "true":
        partial = [x for x in reader.summary.get("partial_episodes", "").split(",") if x]
        warning = (
            f"{path}: a recovered shard (rewritten from the intact chunks of "
            f"{reader.summary.get('recovered_from', 'a damaged file')}); {len(partial)} partial "
            "episode(s) lost rows"
        )
        log.info(warning)
    elif reader.summary is not None and not summary_ok:
        warning = f"{path}: the writer did not finish cleanly (shard_summary complete=false)"
        log.warning(warning)
    return ShardData(
        path=path,
        columns=columns,
        metadata=reader.metadata or {},
        summary=reader.summary,
        complete=complete,
        messages_read=messages_read,
        recovered=lost,
        warning=warning,
        bytes_unreadable=reader.unreadable,
        messages_found=found,
        bad_chunks=reader.bad_chunks,
    )


__all__ = ["MAGIC", "ShardData", "read_shard"]
