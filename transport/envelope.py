"""The message envelope: (version, mission, run, iteration, sender, body) as a msgpack map.

Decoding is the edge of the process: bytes from the wire become a validated ``Envelope`` or
an ``EnvelopeError`` with the reason, never any other exception. Sizes are capped before and
during unpacking, so a hostile payload cannot make the process allocate much.
"""

from __future__ import annotations

from typing import Any, Literal

import msgpack
from pydantic import BaseModel, ConfigDict, Field, ValidationError

VERSION = 1
MAX_BINARY = 64 * 1024
"""Largest binary field: a frame's JPEG (``drivers/frames.py: MAX_FRAME_BYTES``; 5-10 kB in practice)
and a response of the largest map (64 x 64 cells x 8 bytes = 32 kB) fit; nothing bigger does."""
MAX_PAYLOAD = 4 * MAX_BINARY
"""Largest accepted message: a body with a couple of the largest binary fields and its envelope."""

MAX_ID = 2**31 - 1


class Rejected(ValueError):
    """A message refused at the edge. ``reason`` is the short name it is counted under."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


class EnvelopeError(Rejected):
    """A payload that is not a valid envelope."""


class WireModel(BaseModel):
    """Base of every model validated at the edge: strict types, no unknown fields, immutable."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)


def validate(model: type[WireModel], data: Any, error: type[Rejected], reason: str) -> Any:
    """``model.model_validate(data)``, or ``error(reason, "<field>: <problem>")`` naming the first bad field."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or model.__name__
        raise error(reason, f"{where}: {first['msg']}") from None


class Envelope(WireModel):
    """What every mesh message carries around its body."""

    version: Literal[1] = 1  # (VERSION)
    mission: str = Field(min_length=1, max_length=64)
    run: int = Field(ge=0, le=MAX_ID)
    iteration: int = Field(ge=0, le=MAX_ID)
    sender: int = Field(ge=0, le=MAX_ID)
    body: dict[str, Any]


def encode(envelope: Envelope) -> bytes:
    return pack(envelope.mission, envelope.run, envelope.iteration, envelope.sender, envelope.body)


def pack(mission: str, run: int, iteration: int, sender: int, body: dict[str, Any]) -> bytes:
    """Encode without building a model (the hot path: values come from our own agent)."""
    return msgpack.packb(
        {"version": VERSION, "mission": mission, "run": run, "iteration": iteration, "sender": sender, "body": body},
        use_bin_type=True,
    )


def decode(payload: bytes) -> Envelope:
    """Bytes from the wire -> a validated envelope, or ``EnvelopeError``."""
    if len(payload) > MAX_PAYLOAD:
        raise EnvelopeError("oversize", f"{len(payload)} bytes")
    try:
        data = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=False,
            max_str_len=1024,
            max_bin_len=MAX_BINARY,
            max_array_len=65536,
            max_map_len=65536,
        )
    except Exception as exc:  # msgpack raises ValueError, ExtraData, StackError, TypeError, UnicodeDecodeError...
        raise EnvelopeError("undecodable", f"{type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise EnvelopeError("invalid", f"not a map but {type(data).__name__}")
    return validate(Envelope, data, EnvelopeError, "invalid")
