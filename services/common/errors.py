"""The exception hierarchy of aisle.

Every error aisle raises on purpose derives from :class:`AisleError`, so a caller can catch
"anything aisle rejected" in one clause and still tell the cases apart::

    AisleError
    ├── KeyExprError        a key expression chunk that zenoh would reject or misroute
    ├── CodecError          a payload that cannot be encoded or decoded
    │   ├── DecodeError         bytes that are not a valid message of the tagged type
    │   ├── UnexpectedMessage   a valid message of a type the receiver does not accept
    │   └── InvalidMessage      a well-formed message holding absurd values (validate.py)
    ├── LayoutError         an invalid warehouse layout (also a ValueError)
    ├── ConfigError         invalid settings or command-line options
    └── RequestFailed       a request over the bus got no valid answer (in bus.py)
"""

from __future__ import annotations


class AisleError(Exception):
    """Base class of every error aisle raises deliberately."""


class KeyExprError(AisleError, ValueError):
    """A key-expression chunk (site, id, service name) is empty or holds reserved characters."""


class CodecError(AisleError):
    """A payload could not be encoded or decoded."""


class DecodeError(CodecError):
    """The bytes are not a valid message of the type named by their encoding tag."""


class UnexpectedMessage(CodecError):
    """A well-formed message arrived whose type the receiver does not accept."""


class InvalidMessage(CodecError):
    """A well-formed message holds a value no aisle service sends (NaN, absurd time, bad id,
    oversized plan): see :mod:`services.common.validate`."""


class ConfigError(AisleError, ValueError):
    """Settings or command-line options are invalid."""
