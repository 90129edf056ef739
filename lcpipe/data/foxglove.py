"""Optional Foxglove topics: ``/scene`` (a cube per vehicle per step) and ``/road`` (lane lines).

Foxglove's 3D panel draws ``foxglove.SceneUpdate`` messages. The schema is a subset of the
official ``foxglove`` protobuf schemas (https://github.com/foxglove/foxglove-sdk,
``schemas/proto/foxglove``) with the same package, message names and field numbers, built here
with ``descriptor_pb2`` so no generated code is needed: ``SceneUpdate`` (deletions 1, entities 2),
``SceneEntityDeletion`` (timestamp 1, type 2, id 3), ``SceneEntity`` (timestamp 1, frame_id 2,
id 3, lifetime 4, frame_locked 5, cubes 8, lines 11), ``CubePrimitive`` (pose 1, size 2,
color 3), ``LinePrimitive`` (type 1 — ``LINE_STRIP`` 0, ``LINE_LOOP`` 1, ``LINE_LIST`` 2 —, pose 2,
thickness 3, scale_invariant 4, points 5, color 6, colors 7, indices 8), ``Pose`` (position 1,
orientation 2), ``Vector3`` and ``Point3`` (x, y, z), ``Quaternion`` (x, y, z, w), ``Color``
(r, g, b, a), with ``google.protobuf.Timestamp``/``Duration``. Both topics use this one schema.

``/scene``: each step's message first deletes all entities older than the step (deletion type
ALL; deletions act on the entities of their own topic only, so the road stays), then adds an
entity per vehicle with the stable id ``w{world}-v{vehicle_id}`` in frame ``world``: a
length × width × height cube (:class:`SceneOptions`: the scenario's ``traffic.vehicle_length_m``
and ``vehicle_width_m``, 1.5 m high) at (x_m, y_m, height / 2) yawed by yaw_rad, coloured by
``lc_status``.

``/road``: one message, at the first step's time: an entity ``road`` in frame ``world`` with
lifetime 0 (shown until replaced; after a seek Foxglove backfills each topic's last message
before the playhead, so it stays on screen), holding one ``LINE_STRIP`` per polyline of
:attr:`SceneOptions.lane_lines` at z = 0 — the road's right edge, the lane boundaries, the left
edge (``Road.lane_lines_world``): the edges solid white 0.25 m wide, the lane boundaries grey
0.12 m wide (widths in metres, not scale-invariant), each with an explicit identity pose.

The cube encoder is vectorized: entities whose ids have the same number of digits have the same
byte layout, so each such group is one (rows × bytes) numpy table filled column-block by
column-block (no Python work per vehicle). Entities are emitted grouped by id length, not in row
order (their order carries no meaning in a SceneUpdate). The road's points are one such table too.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence

import numpy as np
from google.protobuf import descriptor_pb2, duration_pb2, timestamp_pb2

from .encode import varint_bytes

SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
FRAME_ID = "world"
ROAD_ENTITY_ID = "road"
VEHICLE_SIZE_M = (4.5, 1.8, 1.5)  # default length, width, height of the drawn cube [m]
#: RGBA per LaneChangeStatus: keeping grey-blue, waiting yellow, changing green, returning red.
STATUS_COLORS = np.array(
    [[0.55, 0.62, 0.75, 0.9], [0.95, 0.8, 0.2, 0.9], [0.2, 0.8, 0.35, 0.9], [0.9, 0.25, 0.2, 0.9]]
)
#: (thickness [m], RGBA) of the road edges and of the lane boundaries.
EDGE_STYLE = (0.25, (1.0, 1.0, 1.0, 1.0))
LANE_STYLE = (0.12, (0.6, 0.6, 0.6, 1.0))


@dataclasses.dataclass(frozen=True, eq=False)
class SceneOptions:
    """What the Foxglove topics draw: the vehicle cube's size and the road's lane lines.

    ``lane_lines`` are world (x, y) polylines in ``Road.lane_lines_world`` order: the right road
    edge first, the left one last, the lane boundaries between (empty: a ``road`` entity with no
    lines). ``ShardWriter(..., foxglove=True)`` uses the defaults.
    """

    vehicle_length_m: float = VEHICLE_SIZE_M[0]
    vehicle_width_m: float = VEHICLE_SIZE_M[1]
    vehicle_height_m: float = VEHICLE_SIZE_M[2]
    lane_lines: Sequence[tuple[np.ndarray, np.ndarray]] = ()

    def __post_init__(self) -> None:
        for name in ("vehicle_length_m", "vehicle_width_m", "vehicle_height_m"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"SceneOptions.{name} = {value}: must be a positive length")
            object.__setattr__(self, name, value)
        lines = []
        for i, line in enumerate(self.lane_lines):
            x, y = (np.ascontiguousarray(v, dtype="<f8") for v in line)
            if (
                x.ndim != 1
                or x.shape != y.shape
                or not (np.isfinite(x).all() and np.isfinite(y).all())
            ):
                raise ValueError(
                    f"SceneOptions.lane_lines[{i}]: x and y must be finite 1-d arrays of equal "
                    f"length, got shapes {x.shape} and {y.shape}"
                )
            lines.append((x, y))
        object.__setattr__(self, "lane_lines", tuple(lines))

    @property
    def vehicle_size_m(self) -> tuple[float, float, float]:
        return (self.vehicle_length_m, self.vehicle_width_m, self.vehicle_height_m)


_FDP = descriptor_pb2.FieldDescriptorProto
_DOUBLE, _MSG, _STR, _BOOL, _ENUM, _FIXED32 = (
    _FDP.TYPE_DOUBLE,
    _FDP.TYPE_MESSAGE,
    _FDP.TYPE_STRING,
    _FDP.TYPE_BOOL,
    _FDP.TYPE_ENUM,
    _FDP.TYPE_FIXED32,
)
_OPT, _REP = _FDP.LABEL_OPTIONAL, _FDP.LABEL_REPEATED
#: Enums nested in a message: (message, enum) → values.
_ENUMS = {
    ("SceneEntityDeletion", "Type"): (("MATCHING_ID", 0), ("ALL", 1)),
    ("LinePrimitive", "Type"): (("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)),
}

_MESSAGES: tuple[tuple[str, tuple[tuple[str, int, int, int, str], ...]], ...] = (
    (
        "Vector3",
        (("x", 1, _DOUBLE, _OPT, ""), ("y", 2, _DOUBLE, _OPT, ""), ("z", 3, _DOUBLE, _OPT, "")),
    ),
    (
        "Quaternion",
        tuple((c, i + 1, _DOUBLE, _OPT, "") for i, c in enumerate("xyzw")),
    ),
    (
        "Point3",
        (("x", 1, _DOUBLE, _OPT, ""), ("y", 2, _DOUBLE, _OPT, ""), ("z", 3, _DOUBLE, _OPT, "")),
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
        "LinePrimitive",
        (
            ("type", 1, _ENUM, _OPT, ".foxglove.LinePrimitive.Type"),
            ("pose", 2, _MSG, _OPT, ".foxglove.Pose"),
            ("thickness", 3, _DOUBLE, _OPT, ""),
            ("scale_invariant", 4, _BOOL, _OPT, ""),
            ("points", 5, _MSG, _REP, ".foxglove.Point3"),
            ("color", 6, _MSG, _OPT, ".foxglove.Color"),
            ("colors", 7, _MSG, _REP, ".foxglove.Color"),
            ("indices", 8, _FIXED32, _REP, ""),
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
            ("lines", 11, _MSG, _REP, ".foxglove.LinePrimitive"),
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
        for (owner, enum), values in _ENUMS.items():
            if owner == name:
                ed = md.enum_type.add(name=enum)
                for value_name, number in values:
                    ed.value.add(name=value_name, number=number)
    return fd


@functools.cache
def scene_schema_data() -> bytes:
    """Serialized ``FileDescriptorSet`` for ``foxglove.SceneUpdate`` (with its dependencies):
    the schema of ``/scene`` and ``/road``."""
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


@functools.cache
def _cube_template(size_m: tuple[float, float, float]) -> tuple[bytes, tuple[int, ...], int]:
    """``SceneEntity.cubes`` field of a ``size_m`` cube with sentinel pose; the offsets of the
    seven pose doubles and of the first colour double."""
    cube = _field(
        8,
        _field(1, _field(1, _doubles(_SENTINELS[0:3])) + _field(2, _doubles(_SENTINELS[3:7])))
        + _field(2, _doubles(size_m))
        + _field(3, _doubles((0.0, 0.0, 0.0, 0.0))),
    )
    slots = tuple(cube.index(np.float64(s).tobytes()) for s in _SENTINELS[:7])
    return cube, slots, len(cube) - 4 * 9 + 1  # the four colour doubles are the last 36 bytes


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
    """Encodes the ``/scene`` message of a step from its (coerced) ``/traffic`` columns, and the
    one ``/road`` message."""

    def __init__(self, options: SceneOptions | None = None) -> None:
        self.options = options if options is not None else SceneOptions()
        self._cube, self._cube_slots, self._color_slot = _cube_template(self.options.vehicle_size_m)

    def encode_road(self, log_time_ns: int) -> bytes:
        """The ``/road`` message: entity ``road`` (lifetime 0) with a line strip per lane line."""
        lines = self.options.lane_lines
        body = (
            _field(1, _timestamp(log_time_ns))
            + _field(2, FRAME_ID.encode())
            + _field(3, ROAD_ENTITY_ID.encode())
            + _field(4, b"")  # lifetime 0: until replaced
        )
        for i, (x, y) in enumerate(lines):
            edge = i == 0 or i == len(lines) - 1
            thickness, color = EDGE_STYLE if edge else LANE_STYLE
            body += _field(11, _line_strip(x, y, thickness, color))
        return _field(2, body)  # SceneUpdate.entities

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
        values[:, 2] = self.options.vehicle_height_m / 2
        values[:, 3:5] = 0.0
        values[:, 5] = np.sin(yaw / 2)
        values[:, 6] = np.cos(yaw / 2)
        status = np.minimum(traffic["lc_status"], len(STATUS_COLORS) - 1)
        colors = STATUS_COLORS[status]
        world = traffic["world"].astype(np.uint64)
        vid = traffic["vehicle_id"].astype(np.uint64)
        ndw, ndv = _ndigits(world), _ndigits(vid)
        parts = [deletion]
        cube_tpl, cube_slots, color_slot = self._cube, self._cube_slots, self._color_slot
        cube_len = len(cube_tpl)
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
            cube[:] = np.frombuffer(cube_tpl, np.uint8)
            for k, slot in enumerate(cube_slots):
                cube[:, slot : slot + 8] = values[rows, k : k + 1].view(np.uint8)
            for k in range(4):
                slot = color_slot + 9 * k
                cube[:, slot : slot + 8] = colors[rows, k : k + 1].view(np.uint8)
            parts.append(table.tobytes())
        return b"".join(parts)


_IDENTITY_POSE = _field(1, _doubles((0.0, 0.0, 0.0))) + _field(2, _doubles((0.0, 0.0, 0.0, 1.0)))
_POINT_HEAD = _field(5, _doubles((0.0, 0.0, 0.0)))[:2]  # LinePrimitive.points tag and length


def _line_strip(x: np.ndarray, y: np.ndarray, thickness: float, color: tuple[float, ...]) -> bytes:
    """A ``LinePrimitive`` (type LINE_STRIP = 0, the default, not written) through (x, y, 0)."""
    n = len(x)
    point = _POINT_HEAD + _doubles((0.0, 0.0, 0.0))
    table = np.empty((n, len(point)), np.uint8)
    table[:] = np.frombuffer(point, np.uint8)
    for k, values in enumerate((x, y)):
        at = len(_POINT_HEAD) + 9 * k + 1
        table[:, at : at + 8] = np.asarray(values, np.float64)[:, None].view(np.uint8)
    return (
        _field(2, _IDENTITY_POSE)
        + b"\x19"
        + np.float64(thickness).tobytes()  # thickness (3); scale_invariant (4) false
        + table.tobytes()
        + _field(6, _doubles(color))
    )


__all__ = [
    "ROAD_ENTITY_ID",
    "SCENE_SCHEMA_NAME",
    "SceneEncoder",
    "SceneOptions",
    "scene_schema_data",
]
