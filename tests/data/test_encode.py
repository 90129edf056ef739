"""The numpy encoder is byte-identical to protobuf's own serializer, and the decoder inverts it."""

from __future__ import annotations

import numpy as np
import pytest

from lcpipe.data import MESSAGES, decode_column, encode_step, message_class
from lcpipe.data.encode import decode_varints, encode_varints, unzigzag32, varint_bytes, zigzag32
from lcpipe.errors import DataFormatError

from .conftest import random_columns


def _reference(spec, step, time_s, arrays) -> bytes:
    msg = message_class(spec)(step=step, time_s=time_s)
    for name, values in arrays.items():
        getattr(msg, name).extend(values.tolist())
    return msg.SerializeToString()


@pytest.mark.parametrize("spec", MESSAGES, ids=lambda s: s.name)
@pytest.mark.parametrize("n", [0, 1, 2, 17, 300])
def test_encode_matches_serialize_to_string(spec, n):
    rng = np.random.default_rng(n)
    for trial in range(3):
        arrays = random_columns(spec, n, rng)
        step = [0, 1, 2**40 + 3][trial]
        time_s = [0.0, 0.1, -0.0][trial]
        assert encode_step(spec, step, time_s, arrays) == _reference(spec, step, time_s, arrays)


@pytest.mark.parametrize("spec", MESSAGES, ids=lambda s: s.name)
def test_encode_extreme_values(spec):
    edge = {
        "uint32": np.array([0, 1, 127, 128, 16383, 16384, 2**31, 2**32 - 1], np.uint32),
        "uint64": np.array([0, 127, 128, 2**35, 2**56, 2**63, 2**64 - 2, 2**64 - 1], np.uint64),
        "sint32": np.array([0, -1, 1, -64, 64, -(2**31), 2**31 - 1, -65], np.int32),
        "bool": np.array([0, 1, 1, 0, 0, 0, 1, 1], bool),
        "float": np.array([0, -0.0, 1e-40, -3.4e38, np.inf, -np.inf, 1.5, 2.0], np.float32),
        "double": np.array([0, -0.0, 5e-324, 1.7e308, np.inf, -np.inf, 1.5, 2.0]),
    }
    arrays = {f.name: edge[f.proto_type] for f in spec.columns}
    data = encode_step(spec, 2**64 - 1, 1e9, arrays)
    assert data == _reference(spec, 2**64 - 1, 1e9, arrays)
    parsed = message_class(spec).FromString(data)
    for f in spec.columns:
        assert np.array_equal(np.asarray(getattr(parsed, f.name), f.dtype), arrays[f.name])


def test_empty_message_is_empty_bytes():
    for spec in MESSAGES:
        assert encode_step(spec, 0, 0.0, {}) == b""
        empty = {f.name: np.empty(0, f.dtype) for f in spec.columns}
        assert encode_step(spec, 3, 0.3, empty) == _reference(spec, 3, 0.3, {})


def test_varints_round_trip_and_match_python():
    rng = np.random.default_rng(1)
    values = rng.integers(0, 2**63, 5000, dtype=np.uint64) >> rng.integers(0, 64, 5000).astype(
        np.uint64
    )
    values[:4] = [0, 127, 128, 2**63 - 1]
    data = encode_varints(values)
    assert data == b"".join(varint_bytes(int(v)) for v in values)
    assert np.array_equal(decode_varints(data), values)
    full = np.array([2**64 - 1, 0, 2**64 - 2], np.uint64)
    assert np.array_equal(decode_varints(encode_varints(full)), full)
    small = np.arange(100, dtype=np.uint32)
    assert encode_varints(small) == bytes(range(100))
    assert decode_varints(b"").size == 0


def test_zigzag_round_trip():
    n = np.array([0, -1, 1, -2, 2, -(2**31), 2**31 - 1], np.int32)
    z = zigzag32(n)
    assert z.tolist() == [0, 1, 2, 3, 4, 2**32 - 1, 2**32 - 2]
    assert np.array_equal(unzigzag32(z.astype(np.uint64)), n)


def test_decode_column_inverts_payloads():
    rng = np.random.default_rng(2)
    for spec in MESSAGES:
        arrays = random_columns(spec, 50, rng)
        parsed = message_class(spec).FromString(encode_step(spec, 1, 0.1, arrays))
        for f in spec.columns:
            # re-encode the field alone and decode it with the numpy decoder
            alone = message_class(spec)()
            getattr(alone, f.name).extend(getattr(parsed, f.name))
            raw = alone.SerializeToString()
            # tag (1-2 bytes) + length varint, then the payload
            tag_len = 1 if f.number < 16 else 2
            length, pos = _read_varint(raw, tag_len)
            payload = bytearray(raw[pos : pos + length])
            assert np.array_equal(decode_column(f, payload), arrays[f.name])


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7


def test_decode_rejects_truncated_varints():
    with pytest.raises(DataFormatError):
        decode_varints(b"\x01\x81")
    with pytest.raises(DataFormatError):
        decode_varints(b"\xff" * 11 + b"\x01")


def test_encode_validates_arrays():
    spec = MESSAGES[2]  # events
    rng = np.random.default_rng(3)
    good = random_columns(spec, 3, rng)
    with pytest.raises(ValueError, match="unknown"):
        encode_step(spec, 0, 0.0, {**good, "typo_m": np.zeros(3)})
    with pytest.raises(ValueError, match="missing"):
        encode_step(spec, 0, 0.0, {k: v for k, v in good.items() if k != "kind"})
    with pytest.raises(ValueError, match="rows"):
        encode_step(spec, 0, 0.0, {**good, "kind": np.zeros(2, np.uint32)})
    with pytest.raises(TypeError, match="kind"):
        encode_step(spec, 0, 0.0, {**good, "kind": np.zeros(3)})
    # integer and list inputs of another integer dtype are converted
    converted = {**good, "kind": [1, 2, 3], "world": good["world"].astype(np.int64)}
    assert encode_step(spec, 0, 0.0, converted) == _reference(
        spec, 0, 0.0, {**good, "kind": np.array([1, 2, 3], np.uint32)}
    )
