"""The wire format: pydantic models carried as msgpack maps with a protocol version `v`.

Every payload on the bus is one `Message` subclass.  `decode` never raises anything but
`WireError`, whose message says precisely what was wrong (size, encoding, schema, version),
so a service can answer bad input with a reason instead of crashing.
"""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import msgpack
from pydantic import BaseModel, ConfigDict, ValidationError

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 64 * 1024  # bytes; larger payloads are refused before decoding

M = TypeVar("M", bound="Message")


class WireError(ValueError):
    """A payload that cannot be accepted; str(err) is the reason sent back to the peer."""


class Message(BaseModel):
    """Base of every bus payload: strict fields, a version, msgpack on the wire."""

    model_config = ConfigDict(extra="forbid", frozen=False)
    #: the key expression pattern this message travels on (for docs/protocol.md)
    KEY: ClassVar[str] = ""

    v: int = PROTOCOL_VERSION

    def encode(self) -> bytes:
        return msgpack.packb(self.model_dump(mode="json"), use_bin_type=True)

    @classmethod
    def decode(cls: type[M], payload: bytes | bytearray | memoryview | Any) -> M:
        return decode(cls, payload)


def to_bytes(payload: Any) -> bytes:
    """Bytes of a Zenoh payload (ZBytes), or of bytes-like input."""
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return bytes(payload)
    to_b = getattr(payload, "to_bytes", None)
    if to_b is not None:
        return to_b()
    raise WireError(f"payload of type {type(payload).__name__} is not bytes")


def _describe(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(root)"
        parts.append(f"{loc}: {e['msg']}")
    return "; ".join(parts)


def decode(cls: type[M], payload: Any) -> M:
    """Decode and validate one payload as `cls`, or raise WireError with the reason."""
    raw = to_bytes(payload)
    if len(raw) > MAX_PAYLOAD:
        raise WireError(f"payload too large: {len(raw)} bytes > {MAX_PAYLOAD}")
    if not raw:
        raise WireError("empty payload: expected a msgpack map")
    try:
        obj = msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated exception types
        raise WireError(f"undecodable payload: not msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise WireError(f"expected a msgpack map, got {type(obj).__name__}")
    version = obj.get("v", PROTOCOL_VERSION)
    if type(version) is not int or version != PROTOCOL_VERSION:  # True and 1.0 equal 1, but are no version
        raise WireError(f"unsupported protocol version {version!r} (this service speaks v{PROTOCOL_VERSION})")
    try:
        return cls.model_validate(obj)
    except ValidationError as exc:
        raise WireError(f"invalid {cls.__name__}: {_describe(exc)}") from None
