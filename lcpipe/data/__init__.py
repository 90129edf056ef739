"""The on-disk format: step schemas, MCAP shard writer and reader, datasets.

numpy, mcap, protobuf, zstandard and pyarrow only — never torch, never the simulator.
"""

from .dataset import (
    Manifest,
    ShardEntry,
    add_shard,
    create_dataset,
    dataset_id,
    is_eval_episode,
    load_manifest,
    verify_dataset,
)
from .encode import decode_column, encode_step
from .foxglove import SceneOptions
from .reader import ShardData, read_shard
from .schemas import (
    AGENTS,
    EVENTS,
    FORMAT_VERSION,
    MESSAGES,
    TOPICS,
    TRAFFIC,
    AgentKind,
    EventKind,
    FieldSpec,
    LaneChangeStatus,
    MessageSpec,
    file_descriptor_set,
    message_class,
    schema_data,
)
from .writer import SHARD_METADATA, SUMMARY_METADATA, ShardWriter

__all__ = [
    "AGENTS",
    "EVENTS",
    "FORMAT_VERSION",
    "MESSAGES",
    "SHARD_METADATA",
    "SUMMARY_METADATA",
    "TOPICS",
    "TRAFFIC",
    "AgentKind",
    "EventKind",
    "FieldSpec",
    "LaneChangeStatus",
    "Manifest",
    "MessageSpec",
    "SceneOptions",
    "ShardData",
    "ShardEntry",
    "ShardWriter",
    "add_shard",
    "create_dataset",
    "dataset_id",
    "decode_column",
    "encode_step",
    "file_descriptor_set",
    "is_eval_episode",
    "load_manifest",
    "message_class",
    "read_shard",
    "schema_data",
    "verify_dataset",
]
