"""Protobuf payloads tagged with their message type.

A payload travels with the zenoh encoding ``application/protobuf;aisle.v1.<Message>``. The
receiver checks the tag against the types it accepts *before* parsing, so a message of the
wrong type is never misread as the right one (protobuf would happily parse many unrelated
byte strings). This module is pure: it names encodings as strings and never imports zenoh.
"""

from __future__ import annotations

from collections.abc import Iterable

from google.protobuf.message import DecodeError as _PbDecodeError
from google.protobuf.message import Message

from services.common.errors import DecodeError, UnexpectedMessage
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.validate import check_message, check_payload_size

ENCODING_PREFIX = "application/protobuf;"
"""Every aisle payload's encoding starts with this; the schema is the full message name."""

MESSAGE_TYPES: dict[str, type[Message]] = {
    descriptor.full_name: getattr(pb, name)
    for name, descriptor in pb.DESCRIPTOR.message_types_by_name.items()
}
"""Every message type of the v1 schema, by full name (``aisle.v1.RobotState``)."""


def encoding_of(message_type: type[Message]) -> str:
    """The encoding string that tags payloads of ``message_type``."""
    return ENCODING_PREFIX + message_type.DESCRIPTOR.full_name


def encode(message: Message) -> tuple[bytes, str]:
    """Serialise ``message``; returns the bytes and the encoding tag to send them with."""
    return message.SerializeToString(), encoding_of(type(message))


def message_name(encoding: str) -> str:
    """The full message name from an encoding tag; raises DecodeError for foreign encodings."""
    if not encoding.startswith(ENCODING_PREFIX):
        raise DecodeError(f"encoding {encoding!r} is not an aisle protobuf encoding")
    return encoding[len(ENCODING_PREFIX) :]


def decode(
    payload: bytes,
    encoding: str,
    accept: type[Message] | Iterable[type[Message]] | None = None,
) -> Message:
    """Parse ``payload`` as the message its ``encoding`` names.

    ``accept`` restricts the types the caller takes (one type or several; ``None``: any v1
    message). Raises DecodeError when the tag is foreign or unknown or the bytes do not parse,
    and UnexpectedMessage when the message is well tagged but not of an accepted type.
    """
    name = message_name(encoding)
    message_type = MESSAGE_TYPES.get(name)
    if message_type is None:
        raise DecodeError(f"unknown message type {name!r}")
    if accept is not None:
        accepted = (accept,) if isinstance(accept, type) else tuple(accept)
        if message_type not in accepted:
            names = ", ".join(t.DESCRIPTOR.full_name for t in accepted)
            raise UnexpectedMessage(f"got {name}, expected {names}")
    check_payload_size(len(payload))
    message = message_type()
    try:
        message.ParseFromString(payload)
    except (_PbDecodeError, RuntimeError, ValueError) as exc:
        raise DecodeError(f"payload is not a valid {name}: {exc}") from exc
    check_message(message)
    return message
