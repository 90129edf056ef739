"""Optional ``/scene`` topic: a ``foxglove.SceneUpdate`` with one cube per vehicle per step.

Foxglove's 3D panel draws ``foxglove.SceneUpdate`` messages. The schema is a subset of the
official ``foxglove`` protobuf schemas (https://github.com/foxglove/foxglove-sdk,
``schemas/proto/foxglove``) with the same package, message names and field numbers, built here
with ``descriptor_pb2`` so no generated code is needed: ``SceneUpdate`` (deletions 1, entities 2),
``SceneEntityDeletion`` (timestamp 1, type 2, id 3), ``SceneEntity`` (timestamp 1, frame_id 2,
id 3, lifetime 4, frame_locked 5, cubes 8), ``CubePrimitive`` (pose 1, size 2, color 3), ``Pose``
(position 1, orientation 2), ``Vector3`` (x, y, z), ``Quaternion`` (x, y, z, w), ``Color`` (r, g, b,
a), with ``google.protobuf.Timestamp``/``Duration``.

Each message first deletes all entities older than the step (deletion type ALL), then adds an
entity per vehicle with the stable id ``w{world}-v{vehicle_id}`` in frame ``world``: a
4.5 × 1.8 × 1.5 m cube at (x_m, y_m, 0.75 m) yawed by yaw_rad, coloured by ``lc_status``.

The encoder is vectorized: entities whose ids have the same number of digits have the same byte
layout, so each such group is one (rows × bytes) numpy table filled column-block by column-block
(no Python work per vehicle). Entities are emitted grouped by id length, not in row order (their
order carries no meaning in a SceneUpdate).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import numpy as np
from google.protobuf import descriptor_pb2, duration_pb2, timestamp_pb2

from .encode import varint_bytes

SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
FRAME_ID = "world"
VEHICLE_SIZE_M = (4.5, 1.8, 1.5)  # length, width, height of the drawn cube [m]
#: RGBA per LaneChangeStatus: keeping grey-blue, waiting yellow, changing green, returning red.
STATUS_COLORS = np.array(
    [[0.55, 0.62, 0.75, 0.9], [0.95, 0.8, 0.2, 0.9], [0.2, 0.8, 0.35, 0.9], [0.9, 0.25, 0.2, 0.9]]
)

_FDP = descriptor_pb2.FieldDescriptorProto
_DOUBLE, _MSG, _STR, _BOOL, _ENUM = (
    _FDP.TYPE_DOUBLE,
    _FDP.TYPE_MESSAGE,
    _FDP.TYPE_STRING,
    _FDP.TYPE_BOOL,
    _FDP.TYPE_ENUM,
)
_OPT, _REP = _FDP.LABEL_OPTIONAL, _FDP.LABEL_REPEATED

_MESSAGES: tuple[tuple[str, tuple[tuple[str, int, int, int, str], ...]], ...] = (
    (
        "Vector3",
        (("x", 1, _DOUBLE, _OPT, ""), ("y", 2, _DOUBLE, _OPT, ""), ("z", 3, _DOUBLE, _OPT, "")),
    ),
    (
        "Quaternion",
        tuple((c, i + 1, _DOUBLE, _OPT, "") for i, c in enumerate("xyzw")),
    ),
    ("Color", tuple((c, i + 1, _DOUBLE, _OPT, "") for i, c in enumerate("rgba"))),
    (
        "Pose",
        (
            ("position", 1, _MSG, _OPT, ".foxglove.Vector3"),
            ("orientation", 2, _MSG, _OPT, ".foxglove.Quaternion"),
        ),
    ),
    (
        "CubePrimitive",
        (
            ("pose", 1, _MSG, _OPT, ".foxglove.Pose"),
            ("size", 2, _MSG, _OPT, ".foxglove.Vector3"),
            ("color", 3, _MSG, _OPT, ".foxglove.Color"),
        ),
    ),
    (
        "SceneEntity",
        (
            ("timestamp", 1, _MSG, _OPT, ".google.protobuf.Timestamp"),
            ("frame_id", 2, _STR, _OPT, ""),
            ("id", 3, _STR, _OPT, ""),
            ("lifetime", 4, _MSG, _OPT, ".google.protobuf.Duration"),
            ("frame_locked", 5, _BOOL, _OPT, ""),
            ("cubes", 8, _MSG, _REP, ".foxglove.CubePrimitive"),
        ),
    ),
    (
        "SceneEntityDeletion",
        (
            ("timestamp", 1, _MSG, _OPT, ".google.protobuf.Timestamp"),
            ("type", 2, _ENUM, _OPT, ".foxglove.SceneEntityDeletion.Type"),
            ("id", 3, _STR, _OPT, ""),
        ),
    ),
    (
        "SceneUpdate",
        (
            ("deletions", 1, _MSG, _REP, ".foxglove.SceneEntityDeletion"),
            ("entities", 2, _MSG, _REP, ".foxglove.SceneEntity"),
        ),
    ),
)


def _scene_file() -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(
        name="foxglove/SceneUpdate.proto",
        package="foxglove",
        syntax="proto3",
        dependency=["google/protobuf/timestamp.proto", "google/protobuf/duration.proto"],
    )
    for name, fields in _MESSAGES:
        md = fd.message_type.add(name=name)
        for fname, number, ftype, label, type_name in fields:
            f = md.field.add(name=fname, number=number, type=ftype, label=label)  # type: ignore[arg-type]
            if type_name:
                f.type_name = type_name
        if name == "SceneEntityDeletion":
            ed = md.enum_type.add(name="Type")
            ed.value.add(name="MATCHING_ID", number=0)
            ed.value.add(name="ALL", number=1)
    return fd


@functools.cache
def scene_schema_data() -> bytes:
    """Serialized ``FileDescriptorSet`` for ``foxglove.SceneUpdate`` (with its dependencies)."""
    fds = descriptor_pb2.FileDescriptorSet()
    for module in (timestamp_pb2, duration_pb2):
        proto = descriptor_pb2.FileDescriptorProto()
        module.DESCRIPTOR.CopyToProto(proto)
        fds.file.append(proto)
    fds.file.append(_scene_file())
    return fds.SerializeToString(deterministic=True)


# -----------------------------------------------------------------------------------------------
# Encoding
# -----------------------------------------------------------------------------------------------


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field: tag, varint length, payload."""
    return varint_bytes((number << 3) | 2) + varint_bytes(len(payload)) + payload


def _doubles(values: tuple[float, ...]) -> bytes:
    # x/y/z(/w) doubles, always written (fixed layout), tags 0x09, 0x11, 0x19, 0x21
    return b"".join(
        bytes(((i + 1) << 3 | 1,)) + np.float64(v).tobytes() for i, v in enumerate(values)
    )


# Cube template: the variable doubles are located by writing sentinel values and finding them.
_SENTINELS = tuple(float(np.float64(1e300) * (k + 1)) for k in range(8))
_CUBE = _field(
    8,
    _field(1, _field(1, _doubles(_SENTINELS[0:3])) + _field(2, _doubles(_SENTINELS[3:7])))
    + _field(2, _doubles(VEHICLE_SIZE_M))
    + _field(3, _doubles((0.0, 0.0, 0.0, 0.0))),
)
_CUBE_SLOTS = [_CUBE.index(np.float64(s).tobytes()) for s in _SENTINELS[:7]]
_COLOR_SLOT = len(_CUBE) - 4 * 9 + 1  # the four colour doubles are the cube's last 36 bytes
_POW10 = 10 ** np.arange(1, 20, dtype=np.uint64)


def _ndigits(values: np.ndarray) -> np.ndarray:
    return 1 + np.searchsorted(_POW10, values, side="right")


def _digit_table(values: np.ndarray, nd: int) -> np.ndarray:
    powers = 10 ** np.arange(nd - 1, -1, -1, dtype=np.uint64)
    return ((values[:, None] // powers) % np.uint64(10) + np.uint64(48)).astype(np.uint8)


def _timestamp(log_time_ns: int) -> bytes:
    seconds, nanos = divmod(log_time_ns, 1_000_000_000)
    out = b""
    if seconds:
        out += b"\x08" + varint_bytes(seconds)
    if nanos:
        out += b"\x10" + varint_bytes(nanos)
    return out


class SceneEncoder:
    """Encodes the ``/scene`` message of a step from its (coerced) ``/traffic`` columns."""

    def encode(self, log_time_ns: int, traffic: Mapping[str, np.ndarray]) -> bytes:
        stamp = _field(1, _timestamp(log_time_ns))
        deletion = _field(1, stamp + b"\x10\x01")  # SceneUpdate.deletions: type ALL
        n = len(traffic["x_m"])
        if n == 0:
            return deletion
        head = stamp + _field(2, FRAME_ID.encode())
        yaw = traffic["yaw_rad"].astype(np.float64)
        values = np.empty((n, 7), np.float64)
        values[:, 0] = traffic["x_m"]
        values[:, 1] = traffic["y_m"]
        values[:, 2] = VEHICLE_SIZE_M[2] / 2
        values[:, 3:5] = 0.0
        values[:, 5] = np.sin(yaw / 2)
        values[:, 6] = np.cos(yaw / 2)
        status = np.minimum(traffic["lc_status"], len(STATUS_COLORS) - 1)
        colors = STATUS_COLORS[status]
        world = traffic["world"].astype(np.uint64)
        vid = traffic["vehicle_id"].astype(np.uint64)
        ndw, ndv = _ndigits(world), _ndigits(vid)
        parts = [deletion]
        cube_len = len(_CUBE)
        for key in np.unique(ndw * 32 + ndv):
            dw, dv = int(key) // 32, int(key) % 32
            rows = np.flatnonzero((ndw == dw) & (ndv == dv))
            id_len = 3 + dw + dv
            body_len = len(head) + 2 + id_len + cube_len
            prefix = b"\x12" + varint_bytes(body_len) + head + bytes((0x1A, id_len)) + b"w"
            width = len(prefix) + dw + 2 + dv + cube_len
            table = np.empty((len(rows), width), np.uint8)
            table[:, : len(prefix)] = np.frombuffer(prefix, np.uint8)
            at = len(prefix)
            table[:, at : at + dw] = _digit_table(world[rows], dw)
            at += dw
            table[:, at : at + 2] = np.frombuffer(b"-v", np.uint8)
            at += 2
            table[:, at : at + dv] = _digit_table(vid[rows], dv)
            at += dv
            cube = table[:, at:]
            cube[:] = np.frombuffer(_CUBE, np.uint8)
            for k, slot in enumerate(_CUBE_SLOTS):
                cube[:, slot : slot + 8] = values[rows, k : k + 1].view(np.uint8)
            for k in range(4):
                slot = _COLOR_SLOT + 9 * k
                cube[:, slot : slot + 8] = colors[rows, k : k + 1].view(np.uint8)
            parts.append(table.tobytes())
        return b"".join(parts)


__all__ = ["SCENE_SCHEMA_NAME", "SceneEncoder", "scene_schema_data"]
