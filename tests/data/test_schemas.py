"""The field tables are consistent and the descriptors decode with stock protobuf tooling."""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from lcpipe.data import (
    AGENTS,
    EVENTS,
    FORMAT_VERSION,
    MESSAGES,
    TOPICS,
    TRAFFIC,
    EventKind,
    file_descriptor_set,
    message_class,
    schema_data,
)
from lcpipe.data.schemas import PROTO_TYPES


def test_field_tables_are_well_formed():
    for spec in MESSAGES:
        numbers = [f.number for f in spec.fields]
        names = [f.name for f in spec.fields]
        assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers), spec.name
        assert len(set(names)) == len(names)
        assert [(f.name, f.number) for f in spec.scalars] == [("step", 1), ("time_s", 2)]
        assert all(f.proto_type in PROTO_TYPES for f in spec.fields)
        assert all(f.doc for f in spec.fields)
    assert list(TOPICS) == ["/traffic", "/agents", "/events"]


def test_field_lists_match_the_format():
    assert TRAFFIC.column_names == (
        "world", "vehicle_id", "lane", "target_lane", "lc_status", "s_m", "d_m", "x_m", "y_m",
        "yaw_rad", "heading_rad", "speed_mps", "accel_mps2", "yaw_rate_radps", "desired_speed_mps",
    )  # fmt: skip
    assert EVENTS.column_names == (
        "world", "vehicle_id", "kind", "episode_id", "other_vehicle_id", "lane_from", "lane_to",
    )  # fmt: skip
    assert len(AGENTS.columns) == 30
    assert AGENTS.field("final").proto_type == "bool"
    assert AGENTS.field("target_lane").proto_type == "sint32"
    assert {f.proto_type for f in TRAFFIC.columns[5:]} == {"float"}
    assert [int(k) for k in EventKind] == list(range(1, 11))
    assert FORMAT_VERSION == 1


def test_descriptor_set_builds_classes_in_a_fresh_pool():
    fds = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    for spec in MESSAGES:
        assert schema_data(spec.topic) == file_descriptor_set()
        desc = pool.FindMessageTypeByName(spec.full_name)
        cls = message_factory.GetMessageClass(desc)
        assert [f.name for f in desc.fields] == [f.name for f in spec.fields]
        for f in spec.columns:
            fd = desc.fields_by_name[f.name]
            assert fd.is_packed, f.name
        assert cls.DESCRIPTOR.full_name == message_class(spec).DESCRIPTOR.full_name
    enum = pool.FindEnumTypeByName("lcpipe.EventKind")
    assert enum.values_by_name["EVENT_KIND_COLLISION"].number == EventKind.COLLISION
    assert fds.file[0].syntax == "proto3"
