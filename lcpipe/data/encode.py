"""Protobuf wire encoding and decoding of step messages straight from and to numpy arrays.

A packed repeated field is ``tag, varint(byte length), payload``. The payload of a fixed-width
field (float, double) is the little-endian array bytes (``ndarray.tobytes()``); that of a varint
field (uint32, uint64, bool, sint32 after zigzag) is built for the whole array with numpy ops, one
pass per 7-bit group, never a Python loop per element. Proto3 rules make the output
byte-identical to ``SerializeToString()`` of the generated class: fields in field-number order,
empty repeated fields and zero scalars omitted (a float scalar is zero only when its bits are).

The decoding side (:func:`decode_varints`, :func:`decode_column`) undoes the payloads; walking a
message's tags is the reader's job (:mod:`lcpipe.data.reader`).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Mapping

import numpy as np

from lcpipe.errors import DataFormatError

from .schemas import FieldSpec, MessageSpec

_U7 = np.uint64(7)
_LOW7 = np.uint64(0x7F)
_CONTINUE_SHIFT = np.uint8(7)
#: Bit offsets 7k of the groups k of a varint, by number of groups (a uint64 has at most 10).
_GROUP_SHIFTS = [7 * np.arange(groups, dtype=np.uint64) for groups in range(11)]


@functools.lru_cache(maxsize=4096)
def varint_bytes(value: int) -> bytes:
    """The varint encoding of one non-negative integer (tags, lengths, scalars); cached, as the
    same lengths recur at every step."""
    if value < 0x80:
        return bytes((value,))
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def tag_bytes(number: int, wire_type: int) -> bytes:
    """The encoded tag ``(field number << 3) | wire type``."""
    return varint_bytes((number << 3) | wire_type)


def zigzag32(values: np.ndarray) -> np.ndarray:
    """sint32 zigzag: n ↦ (n << 1) ^ (n >> 31), as uint32 (int32 wrap-around semantics)."""
    n = np.ascontiguousarray(values, dtype=np.int32)
    return (n.view(np.uint32) << np.uint32(1)) ^ (n >> np.int32(31)).view(np.uint32)


def unzigzag32(values: np.ndarray) -> np.ndarray:
    """Inverse of :func:`zigzag32`: z ↦ (z >> 1) ^ −(z & 1), as int32."""
    z = values.astype(np.uint32, copy=False)
    return ((z >> np.uint32(1)) ^ (np.uint32(0) - (z & np.uint32(1)))).view(np.int32)


def encode_varints(values: np.ndarray) -> bytes:
    """Varint-encode an unsigned integer array (uint8/16/32/64) into one byte string."""
    v = np.ascontiguousarray(values)
    if v.dtype.kind != "u":
        raise TypeError(f"encode_varints needs an unsigned array, got {v.dtype}")
    return encode_varint_rows(v.reshape(1, -1))[0]


def encode_varint_rows(values: np.ndarray) -> list[bytes]:
    """Varint-encode each row of a 2-d unsigned array into a byte string of its own, in one pass
    over all rows (the payloads of a message's varint columns).

    Column k of a (values, groups) table holds bits 7k..7k+6 of each value. A value is encoded
    by its column 0 and every column k whose value >> 7k is non-zero, each but the last with the
    continuation bit (set when value >> 7(k+1) is non-zero), so the mask of those columns
    selects the bytes in order.
    """
    rows, n = values.shape
    if values.size == 0:
        return [b""] * rows
    vmax = int(values.max())
    if vmax < 0x80:  # one byte per value
        data = values.astype(np.uint8).tobytes()
        return [data[i : i + n] for i in range(0, rows * n, n)]
    groups = (vmax.bit_length() + 6) // 7
    shifted = values.reshape(-1, 1) >> _GROUP_SHIFTS[groups]
    used = shifted != 0
    used[:, 0] = True
    table = (shifted & _LOW7).astype(np.uint8)
    table[:, :-1] |= used[:, 1:].view(np.uint8) << _CONTINUE_SHIFT
    data = table[used].tobytes()
    ends = np.cumsum(used.ravel())[n * groups - 1 :: n * groups].tolist()
    return [data[start:end] for start, end in zip([0, *ends[:-1]], ends, strict=True)]


def decode_varints(data: bytes | bytearray | memoryview | np.ndarray) -> np.ndarray:
    """Decode a concatenation of varints into a uint64 array (vectorized).

    Each varint ends at a byte below 0x80; starting from that last (most significant) group,
    pass k folds in the group k bytes before the end for every varint longer than k, so the
    work is one pass per byte of the longest varint, over values rather than bytes.
    Raises :class:`DataFormatError` if the last varint is unterminated or one is over 10 bytes.
    """
    b = data if isinstance(data, np.ndarray) else np.frombuffer(data, np.uint8)
    if b.size == 0:
        return np.empty(0, np.uint64)
    term = b < 0x80
    if term.all():
        return b.astype(np.uint64)
    if not term[-1]:
        raise DataFormatError("varint payload ends inside a varint")
    ends = np.flatnonzero(term)
    lengths = np.diff(ends, prepend=-1)
    longest = int(lengths.max())
    if longest > 10:
        raise DataFormatError("varint longer than 10 bytes")
    value = b[ends].astype(np.uint64)
    low = b & np.uint8(0x7F)
    for k in range(1, longest):
        longer = lengths > k
        group = low[np.maximum(ends - k, 0)].astype(np.uint64)
        np.copyto(value, (value << _U7) | group, where=longer)
    return value


def count_varints(data: np.ndarray) -> int:
    """Number of varints in a payload (its terminating bytes)."""
    return int(np.count_nonzero(data < 0x80))


_FIXED, _BOOL, _ZIGZAG, _VARINT = 0, 1, 2, 3


class _Plan:
    """A spec's field table flattened for the hot path (built once per message spec)."""

    def __init__(self, spec: MessageSpec) -> None:
        self.spec = spec
        self.names = spec.column_names
        self.name_set = frozenset(self.names)
        self.columns: list[tuple[str, np.dtype, int, bytes, str]] = []
        for f in spec.columns:
            t = f.type
            how = (
                _FIXED
                if t.wire_type != 0
                else _BOOL
                if t.name == "bool"
                else _ZIGZAG
                if t.zigzag
                else _VARINT
            )
            self.columns.append((f.name, f.dtype, how, tag_bytes(f.number, 2), f.proto_type))
        self.scalars = [
            (f.name, f.type.wire_type, tag_bytes(f.number, f.type.wire_type)) for f in spec.scalars
        ]
        #: The varint columns, encoded together by :func:`_varint_payloads`: unsigned ones first,
        #: then the sint32 ones (zigzag).
        self.unsigned = [name for name, _, how, _, _ in self.columns if how == _VARINT]
        self.zigzag = [name for name, _, how, _, _ in self.columns if how == _ZIGZAG]
        self.empty = {f.name: np.empty(0, f.dtype) for f in spec.columns}


_PLANS: dict[str, _Plan] = {}


def _plan(spec: MessageSpec) -> _Plan:
    plan = _PLANS.get(spec.full_name)
    if plan is None or plan.spec is not spec:
        plan = _PLANS[spec.full_name] = _Plan(spec)
    return plan


def _varint_payloads(plan: _Plan, n: int, cols: Mapping[str, np.ndarray]) -> dict[str, bytes]:
    """The payloads of a message's varint columns, from one encoding pass over all of them.

    The columns are stacked as int64 rows (uint64 values wrap and come back by the view as
    uint64); the sint32 rows are zigzag-encoded together, n ↦ (n << 1) ^ (n >> 63), which equals
    the 32-bit zigzag for int32 values."""
    names = plan.unsigned + plan.zigzag
    block = np.empty((len(names), n), np.int64)
    for row, name in zip(block, names, strict=True):
        row[:] = cols[name]
    signed = block[len(plan.unsigned) :]
    signed[:] = (signed << 1) ^ (signed >> 63)
    return dict(zip(names, encode_varint_rows(block.view(np.uint64)), strict=True))


def coerce_columns(
    spec: MessageSpec, arrays: Mapping[str, np.ndarray]
) -> tuple[int, dict[str, np.ndarray]]:
    """Check a topic's arrays (every column present, none unknown, equal lengths, integer
    columns not given floats) and convert each to a contiguous array of its field dtype. An
    empty mapping is zero rows.

    Returns (number of rows, converted arrays). Raises ``ValueError``/``TypeError`` naming the
    topic and field.
    """
    plan = _plan(spec)
    if not arrays:
        return 0, dict(plan.empty)
    if len(arrays) != len(plan.names) or not plan.name_set.issuperset(arrays):
        unknown = [k for k in arrays if k not in plan.name_set]
        if unknown:
            raise ValueError(
                f"{spec.topic}: unknown field(s) {unknown} (fields: {', '.join(plan.names)})"
            )
        missing = [k for k in plan.names if k not in arrays]
        raise ValueError(f"{spec.topic}: field(s) {missing} missing")
    out: dict[str, np.ndarray] = {}
    n = -1
    for name, dtype, _, _, proto_type in plan.columns:
        a = arrays[name]
        if type(a) is not np.ndarray:
            a = np.asarray(a)
        if a.ndim != 1:
            raise ValueError(f"{spec.topic}.{name}: expected a 1-d array, got shape {a.shape}")
        if n < 0:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise ValueError(f"{spec.topic}.{name}: {a.shape[0]} rows, but {plan.names[0]} has {n}")
        if a.dtype != dtype:
            if a.dtype.kind == "f" and dtype.kind != "f" and a.size:
                raise TypeError(f"{spec.topic}.{name}: {proto_type} field given {a.dtype} values")
            a = a.astype(dtype)
        elif not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        out[name] = a
    return n, out


def encode_step(
    spec: MessageSpec, step: int, time_s: float, arrays: Mapping[str, np.ndarray]
) -> bytes:
    """Encode one step message of ``spec`` byte-identically to ``SerializeToString()``.

    ``arrays`` maps every repeated field name to a 1-d array (see :func:`coerce_columns`); an
    empty mapping encodes a message with no rows.
    """
    n, cols = coerce_columns(spec, arrays)
    return encode_coerced(spec, step, time_s, n, cols)


_ZERO8 = b"\x00" * 8
_PACK_F64 = struct.Struct("<d").pack


def encode_coerced(
    spec: MessageSpec, step: int, time_s: float, n: int, cols: Mapping[str, np.ndarray]
) -> bytes:
    """:func:`encode_step` for arrays already checked and converted by :func:`coerce_columns`."""
    plan = _plan(spec)
    parts: list[bytes] = []
    for name, wire, tag in plan.scalars:
        value = step if name == "step" else time_s
        if wire == 0:
            if value:
                parts += (tag, varint_bytes(int(value)))
        else:
            packed = _PACK_F64(value)
            if packed != _ZERO8:
                parts += (tag, packed)
    if n:
        varints = _varint_payloads(plan, n, cols)
        for name, _, how, tag, _ in plan.columns:
            # fixed-width and bool values are already contiguous in the field dtype (bool: 0/1)
            payload = varints[name] if how in (_ZIGZAG, _VARINT) else cols[name].tobytes()
            parts += (tag, varint_bytes(len(payload)), payload)
    return b"".join(parts)


def decode_column(field: FieldSpec, payload: bytes | bytearray | memoryview) -> np.ndarray:
    """Decode the concatenated packed payload(s) of one repeated field into its numpy dtype.

    The result shares memory with ``payload`` where no conversion is needed (fixed-width
    fields), so pass a ``bytearray`` for a writable array.
    """
    t = field.type
    if t.wire_type != 0:
        if len(payload) % t.dtype.itemsize:
            raise DataFormatError(
                f"field {field.name}: payload of {len(payload)} bytes is not a whole number of "
                f"{t.name} values"
            )
        return np.frombuffer(payload, t.dtype)
    raw = np.frombuffer(payload, np.uint8)
    if t.name == "bool":
        if raw.size and int(raw.max()) > 1:
            return decode_varints(raw) != 0
        return raw.view(np.bool_)
    values = decode_varints(raw)
    if t.zigzag:
        return unzigzag32(values)
    return values.astype(t.dtype, copy=False)
