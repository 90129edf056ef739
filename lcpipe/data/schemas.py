"""Protobuf schemas of the MCAP step topics, defined once as field tables.

Every topic carries one message per simulation step holding *all* vehicles' rows as packed
repeated fields (one array per field), plus two scalars: the step number and the simulated time.
The tables below (name, field number, proto type, doc with unit) are the single source of truth:
the protobuf descriptors (for the MCAP schema records that Foxglove and ``mcap_protobuf`` decode),
the numpy dtypes of the reader's columns, the encoder's field order and the dataset README's
tables are all derived from them.

Format rules (format version 1):

* proto3, package ``lcpipe``, file ``lcpipe/steps.proto``; repeated fields are packed.
* Field numbers 1 and 2 are the scalars ``step`` (uint64) and ``time_s`` (double) in every
  message; repeated fields start at 3. A field number is never reused: a new field gets a new
  number, and a change of meaning or type is a format version bump (with a converter).
* All repeated fields of one message have the same length (the number of rows); proto3 omits
  them all when there are no rows.
* ``episode_id`` is unique within a shard and starts at 1; 0 means "no episode".
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

#: Version of the on-disk format (MCAP layout, schemas, metadata keys, manifest). Readers refuse
#: any other version; a bump comes with a converter.
FORMAT_VERSION = 1

PROTO_PACKAGE = "lcpipe"
PROTO_FILE = "lcpipe/steps.proto"

_FDP = descriptor_pb2.FieldDescriptorProto


@dataclasses.dataclass(frozen=True)
class ProtoType:
    """How one protobuf scalar type maps to the wire and to numpy."""

    name: str
    descriptor_type: int
    wire_type: int  # 0 varint, 1 fixed64, 5 fixed32
    dtype: np.dtype
    zigzag: bool = False


PROTO_TYPES: dict[str, ProtoType] = {
    "uint32": ProtoType("uint32", _FDP.TYPE_UINT32, 0, np.dtype(np.uint32)),
    "uint64": ProtoType("uint64", _FDP.TYPE_UINT64, 0, np.dtype(np.uint64)),
    "sint32": ProtoType("sint32", _FDP.TYPE_SINT32, 0, np.dtype(np.int32), zigzag=True),
    "bool": ProtoType("bool", _FDP.TYPE_BOOL, 0, np.dtype(np.bool_)),
    "float": ProtoType("float", _FDP.TYPE_FLOAT, 5, np.dtype("<f4")),
    "double": ProtoType("double", _FDP.TYPE_DOUBLE, 1, np.dtype("<f8")),
}


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """One field of a step message: a packed repeated column, or a per-message scalar."""

    name: str
    number: int
    proto_type: str
    doc: str
    repeated: bool = True

    @property
    def type(self) -> ProtoType:
        return PROTO_TYPES[self.proto_type]

    @property
    def dtype(self) -> np.dtype:
        """The numpy dtype of the column this field decodes to."""
        return self.type.dtype


@dataclasses.dataclass(frozen=True)
class MessageSpec:
    """A step message: its topic, protobuf name and field table."""

    topic: str
    name: str
    doc: str
    fields: tuple[FieldSpec, ...]

    @property
    def full_name(self) -> str:
        return f"{PROTO_PACKAGE}.{self.name}"

    @property
    def scalars(self) -> tuple[FieldSpec, ...]:
        return tuple(f for f in self.fields if not f.repeated)

    @property
    def columns(self) -> tuple[FieldSpec, ...]:
        """The packed repeated fields, in field-number order."""
        return tuple(f for f in self.fields if f.repeated)

    @property
    def column_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.columns)

    def field(self, name: str) -> FieldSpec:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"{self.full_name} has no field {name!r}")


class LaneChangeStatus(enum.IntEnum):
    """``/traffic`` ``lc_status``: what the vehicle's lane-change module is doing."""

    LANE_KEEPING = 0
    WAITING_FOR_GAP = 1
    CHANGING_LANES = 2
    RETURNING = 3  # returning to the origin lane after an abort


class AgentKind(enum.IntEnum):
    """``/agents`` ``kind``: which manoeuvre the episode is."""

    LANE_CHANGE = 0
    RETURN_AFTER_ABORT = 1


class EventKind(enum.IntEnum):
    """``/events`` ``kind``."""

    ENTERED = 1  # vehicle entered the road
    LEFT = 2  # vehicle left the road at its end
    COMMANDED = 3  # decision module commanded a lane change to lane_to
    GAP_ACCEPTED = 4  # gap module accepted a gap; the manoeuvre (episode) starts
    GAP_REJECTED = 5  # the gap on lane_to was checked and rejected this step
    ABORTED = 6  # gap closed during the manoeuvre; returning to lane_from
    COMPLETED = 7  # reached the target lane centre within the thresholds
    TRUNCATED = 8  # manoeuvre hit its time limit
    COLLISION = 9  # footprints overlap with other_vehicle_id (0: the vehicle left the road)
    COMMAND_EXPIRED = 10  # no acceptable gap within the command's waiting time


_STEP = FieldSpec("step", 1, "uint64", "simulation step number (0 = first step)", repeated=False)
_TIME = FieldSpec("time_s", 2, "double", "simulated time of the step [s]", repeated=False)

TRAFFIC = MessageSpec(
    topic="/traffic",
    name="TrafficStep",
    doc="Every vehicle on the road in every world, after the step's update.",
    fields=(
        _STEP,
        _TIME,
        FieldSpec("world", 3, "uint32", "index of the independent world within the shard"),
        FieldSpec("vehicle_id", 4, "uint64", "vehicle id, unique within its world and shard"),
        FieldSpec("lane", 5, "sint32", "current lane (0 = rightmost)"),
        FieldSpec(
            "target_lane", 6, "sint32", "lane the vehicle is heading for (= lane if keeping)"
        ),
        FieldSpec(
            "lc_status", 7, "uint32", "LaneChangeStatus: 0 keep, 1 wait gap, 2 change, 3 return"
        ),
        FieldSpec("s_m", 8, "float", "arc length along the road [m]"),
        FieldSpec(
            "d_m", 9, "float", "lateral offset from the road's right edge, left positive [m]"
        ),
        FieldSpec("x_m", 10, "float", "world x of the vehicle centre [m]"),
        FieldSpec("y_m", 11, "float", "world y of the vehicle centre [m]"),
        FieldSpec("yaw_rad", 12, "float", "world yaw [rad]"),
        FieldSpec("heading_rad", 13, "float", "heading relative to the lane direction θ [rad]"),
        FieldSpec("speed_mps", 14, "float", "speed v [m/s]"),
        FieldSpec("accel_mps2", 15, "float", "longitudinal acceleration a [m/s^2]"),
        FieldSpec("yaw_rate_radps", 16, "float", "yaw rate ω [rad/s]"),
        FieldSpec("desired_speed_mps", 17, "float", "IDM desired speed v0 [m/s]"),
    ),
)

AGENTS = MessageSpec(
    topic="/agents",
    name="AgentStep",
    doc=(
        "One row per vehicle in a lane-change episode: the RL transition data. A row holds the "
        "state s_t, the action a_t taken from it and the rewards and flags of that transition; "
        "the row with final=true is the state after the episode's last action (its action and "
        "rewards are 0)."
    ),
    fields=(
        _STEP,
        _TIME,
        FieldSpec("world", 3, "uint32", "index of the independent world within the shard"),
        FieldSpec("vehicle_id", 4, "uint64", "vehicle id, unique within its world and shard"),
        FieldSpec("episode_id", 5, "uint64", "episode id, unique within the shard, from 1"),
        FieldSpec("step_index", 6, "uint32", "index of this row within its episode (0 = first)"),
        FieldSpec("kind", 7, "uint32", "AgentKind: 0 lane change, 1 return after abort"),
        FieldSpec("final", 8, "bool", "state after the episode's last action (action, rewards 0)"),
        FieldSpec("speed_mps", 9, "double", "speed v [m/s]"),
        FieldSpec("accel_mps2", 10, "double", "longitudinal acceleration a [m/s^2]"),
        FieldSpec("x_m", 11, "double", "world x of the vehicle centre [m]"),
        FieldSpec("y_m", 12, "double", "world y of the vehicle centre [m]"),
        FieldSpec("s_m", 13, "double", "arc length along the road [m]"),
        FieldSpec("d_m", 14, "double", "lateral offset from the road's right edge [m]"),
        FieldSpec("heading_rad", 15, "double", "heading relative to the lane direction θ [rad]"),
        FieldSpec("yaw_rad", 16, "double", "world yaw [rad]"),
        FieldSpec("yaw_rate_radps", 17, "double", "yaw rate ω [rad/s]"),
        FieldSpec("lane_width_m", 18, "double", "lane width w [m]"),
        FieldSpec("curvature_1pm", 19, "double", "road curvature c at the vehicle [1/m]"),
        FieldSpec("lateral_deviation_m", 20, "double", "target-lane centre minus d, signed [m]"),
        FieldSpec(
            "initial_lateral_deviation_m", 21, "double", "lateral deviation at episode start [m]"
        ),
        FieldSpec("elapsed_s", 22, "double", "time since the episode began [s]"),
        FieldSpec("target_lane", 23, "sint32", "target lane id (0 = rightmost)"),
        FieldSpec("origin_lane", 24, "sint32", "lane the manoeuvre started from"),
        FieldSpec(
            "action_yaw_accel_radps2", 25, "double", "action: yaw acceleration a_yaw [rad/s^2]"
        ),
        FieldSpec("r_acce", 26, "double", "reward −w_acce·|a_yaw| of the action [1]"),
        FieldSpec("r_rate", 27, "double", "reward −w_rate·|ω| after the action [1]"),
        FieldSpec("r_time", 28, "double", "reward −w_time·|Δd_lat| after the action [1]"),
        FieldSpec("terminated", 29, "bool", "the transition ends the episode (target reached)"),
        FieldSpec("truncated", 30, "bool", "the transition hit the episode time limit"),
        FieldSpec("aborted", 31, "bool", "the manoeuvre was aborted (gap closed)"),
        FieldSpec("collided", 32, "bool", "the vehicle collided in this transition"),
    ),
)

EVENTS = MessageSpec(
    topic="/events",
    name="EventStep",
    doc="Discrete events of the step (often none: the message then has no rows).",
    fields=(
        _STEP,
        _TIME,
        FieldSpec("world", 3, "uint32", "index of the independent world within the shard"),
        FieldSpec("vehicle_id", 4, "uint64", "vehicle the event is about"),
        FieldSpec("kind", 5, "uint32", "EventKind (1 ENTERED … 10 COMMAND_EXPIRED)"),
        FieldSpec("episode_id", 6, "uint64", "episode the event belongs to (0 = none)"),
        FieldSpec("other_vehicle_id", 7, "uint64", "other vehicle of a COLLISION, 0 = road edge"),
        FieldSpec("lane_from", 8, "sint32", "lane before the event (origin lane)"),
        FieldSpec("lane_to", 9, "sint32", "lane after the event (target lane)"),
    ),
)

#: The step topics in registration order: channel ids are 1, 2, 3 in this order.
MESSAGES: tuple[MessageSpec, ...] = (TRAFFIC, AGENTS, EVENTS)
TOPICS: dict[str, MessageSpec] = {m.topic: m for m in MESSAGES}

_ENUMS: tuple[tuple[str, type[enum.IntEnum], str], ...] = (
    ("LaneChangeStatus", LaneChangeStatus, "LANE_CHANGE_STATUS"),
    ("AgentKind", AgentKind, "AGENT_KIND"),
    ("EventKind", EventKind, "EVENT_KIND"),
)


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name=PROTO_FILE, package=PROTO_PACKAGE, syntax="proto3")
    for enum_name, py_enum, prefix in _ENUMS:
        ed = fd.enum_type.add(name=enum_name)
        if min(py_enum) != 0:  # proto3 enums must start at 0
            ed.value.add(name=f"{prefix}_UNSPECIFIED", number=0)
        for member in py_enum:
            ed.value.add(name=f"{prefix}_{member.name}", number=int(member))
    for spec in MESSAGES:
        md = fd.message_type.add(name=spec.name)
        for f in spec.fields:
            fdp = md.field.add(
                name=f.name,
                number=f.number,
                type=f.type.descriptor_type,  # type: ignore[arg-type]
                label=_FDP.LABEL_REPEATED if f.repeated else _FDP.LABEL_OPTIONAL,
                json_name=f.name,
            )
            if f.repeated:
                fdp.options.packed = True
    return fd


@functools.cache
def file_descriptor_set() -> bytes:
    """The serialized ``FileDescriptorSet`` of ``lcpipe/steps.proto`` (the MCAP schema data)."""
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(_file_descriptor())
    return fds.SerializeToString(deterministic=True)


def schema_data(topic: str) -> bytes:
    """The MCAP schema record data (encoding ``protobuf``) of a step topic."""
    if topic not in TOPICS:
        raise KeyError(f"unknown topic {topic!r} (known: {', '.join(TOPICS)})")
    return file_descriptor_set()


@functools.cache
def _pool() -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_file_descriptor())
    return pool


def message_class(spec: MessageSpec | str) -> Any:
    """The generated protobuf class of a step message (by spec, topic or full name)."""
    if isinstance(spec, str):
        spec = TOPICS[spec] if spec in TOPICS else _by_full_name(spec)
    return message_factory.GetMessageClass(_pool().FindMessageTypeByName(spec.full_name))


def _by_full_name(name: str) -> MessageSpec:
    for m in MESSAGES:
        if m.full_name == name:
            return m
    raise KeyError(f"unknown message {name!r}")


def empty_columns(spec: MessageSpec) -> dict[str, np.ndarray]:
    """Zero-row columns of a topic (the repeated fields plus ``step`` and ``time_s``)."""
    cols = {f.name: np.empty(0, f.dtype) for f in spec.columns}
    cols["step"] = np.empty(0, np.uint64)
    cols["time_s"] = np.empty(0, np.float64)
    return cols


def schema_markdown() -> str:
    """Markdown tables of every topic's fields (the schema section of ``datasets/README.md``)."""
    lines: list[str] = []
    for spec in MESSAGES:
        lines += [f"### `{spec.topic}` — `{spec.full_name}`", "", spec.doc, ""]
        lines += ["| # | field | proto type | numpy | meaning [unit] |", "|---|---|---|---|---|"]
        for f in spec.fields:
            kind = f.proto_type if not f.repeated else f"repeated {f.proto_type}"
            doc = f.doc.replace("|", "\\|")
            lines.append(f"| {f.number} | `{f.name}` | {kind} | {f.dtype.name} | {doc} |")
        lines.append("")
    for enum_name, py_enum, _ in _ENUMS:
        values = ", ".join(f"{int(m)} `{m.name}`" for m in py_enum)
        lines.append(f"- `{enum_name}`: {values}")
    return "\n".join(lines) + "\n"
