"""Schemas of the log (profile ``granbeam-rig/2``): the protobuf file of sample blocks and
level changes, the well-known ``google.protobuf.DoubleValue`` of the previews, the JSON
schema of node statuses. ``granbeam_rig.desc`` is ``protoc --descriptor_set_out`` of
``granbeam_rig.proto`` (tests/test_log_format.py regenerates and compares it)."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources

PROFILE_NAME = "granbeam-rig"
PROFILE_VERSION = 2
PROFILE = f"{PROFILE_NAME}/{PROFILE_VERSION}"  # MCAP header profile; version 1 wrote "granbeam-rig"

BLOCK_SCHEMA_NAME = "granbeam.rig.SampleBlock"
LEVEL_SCHEMA_NAME = "granbeam.rig.LevelChange"
PREVIEW_SCHEMA_NAME = "google.protobuf.DoubleValue"
STATUS_SCHEMA_NAME = "granbeam.NodeStatus"
V1_BLOCK_SCHEMA_NAME = "granbeam.SampleBlock"  # JSON blocks of profile version 1

STATUS_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": STATUS_SCHEMA_NAME,
    "description": "Low-rate status of one node of the virtual shaker rig",
    "type": "object",
    "properties": {
        "node": {"type": "string"},
        "seq": {"type": "integer"},
        "state": {"type": "string", "enum": ["starting", "running", "finished", "failed"]},
        "virtual_time": {"type": "number", "description": "s of signal processed"},
        "blocks": {"type": "integer"},
        "overruns": {"type": "integer", "description": "blocks finished later than one block after real time"},
        "detail": {"type": "object"},
        "wall_time": {"type": "number"},
    },
    "required": ["node", "seq", "state", "virtual_time", "blocks"],
}


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, indent=1).encode()


@cache
def rig_descriptor_set() -> bytes:
    """FileDescriptorSet of granbeam_rig.proto (the MCAP protobuf schema data)."""
    return resources.files(__package__).joinpath("granbeam_rig.desc").read_bytes()


@cache
def preview_descriptor_set() -> bytes:
    """FileDescriptorSet of google/protobuf/wrappers.proto (DoubleValue)."""
    from google.protobuf import descriptor_pb2, wrappers_pb2

    file = descriptor_pb2.FileDescriptorProto()
    wrappers_pb2.DESCRIPTOR.CopyToProto(file)
    return descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString()


@cache
def message_class(full_name: str):
    """A protobuf message class of granbeam_rig.proto built from the descriptor set
    (no generated code, so any protobuf runtime >= 4.21 serves)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(rig_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))
