"""Shared helpers of the view tests: protobuf decoding from the schema the channel carries."""

from __future__ import annotations

from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def decoder(schema_name: str, schema_data: bytes) -> Any:
    """The protobuf message class of ``schema_name`` from its FileDescriptorSet (as written in
    MCAP schemas and Foxglove advertisements): an independent decoder of the SDK's bytes."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
