"""Recordings in MCAP: what ``watch --record FILE.mcap`` (and ``launch``) write, and read back.

MCAP is what the field's tools open (Foxglove, Lichtblick, Rerun; rosbag2's default format).
One channel per key (``swarmsense/<mission>/drone/<id>/telemetry``, ``.../event``,
``.../frame``, ``.../plan``, ``control``), plus ``swarmsense/<mission>/membership`` for the
agents' liveliness and ``.../unreadable`` for what did not decode (kept, with its key). Every
message is JSON with a JSON schema per kind of channel. A cell's picture is a
``foxglove.CompressedImage`` (the JSON encoding: ``data`` as base64), so an Image panel shows
it; the rest of the frame's fields go to ``.../frame/info``.

Written without chunks and flushed at least every second (``tick``): a hard kill loses at most
the last second, and what is on disk reads back record by record (``read_recording`` stops at a
truncated end instead of failing). ``close`` writes the summary (statistics, channels).
"""

from __future__ import annotations

import base64
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from swarmsense.transport.envelope import EnvelopeError, decode
from swarmsense.transport.keys import agent_of, parse

FLUSH_S = 1.0
"""At most this many seconds of messages are only in memory (a hard kill loses them)."""

_ENVELOPE = {
    "type": "object",
    "properties": {
        "sender": {"type": "integer"},
        "run": {"type": "integer"},
        "body": {"type": "object"},
    },
}
COMPRESSED_IMAGE = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}
"""Foxglove's schema for a compressed picture, in its JSON form (``data`` base64)."""
MEMBERSHIP = {
    "type": "object",
    "properties": {"agent": {"type": ["integer", "null"]}, "key": {"type": "string"}, "alive": {"type": "boolean"}},
}
UNREADABLE = {"type": "object", "properties": {"key": {"type": "string"}, "error": {"type": "string"}}}


def _plain(value: Any) -> Any:
    """JSON-safe: bytes (a frame's JPEG) as base64 text."""
    if isinstance(value, bytes):
        return base64.b64encode(value).decode("ascii")
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def free_name(path: Path) -> Path:
    """``path`` if nothing is there, else ``<stem>.1<suffix>``, ``<stem>.2<suffix>``, ... (the first free)."""
    found, k = path, 0
    while found.exists():
        k += 1
        found = path.with_name(f"{path.stem}.{k}{path.suffix}")
    return found


def _records_text(body: dict[str, Any]) -> dict[str, Any]:
    """A ``records`` batch (``swarm.records_feed``) with its UTF-8 bytes as text: ``{"seq", "at", "text", "files"}``.

    Anything that is not such a batch is kept as it came (``rebuild`` counts it as unreadable).
    """
    text, files = body.get("text"), body.get("files")
    if not isinstance(text, bytes) or not isinstance(files, dict):
        return body
    if not all(isinstance(v, bytes) for v in files.values()):
        return body
    try:
        decoded = {str(name): data.decode("utf-8") for name, data in files.items()}
        return {"seq": body.get("seq"), "at": body.get("at"), "text": text.decode("utf-8"), "files": decoded}
    except UnicodeDecodeError:
        return body


class McapRecorder:
    """Appends what ``watch`` receives to an MCAP file (same ``add``/``close`` as ``Recorder``)."""

    def __init__(self, path: Path, mission_id: str) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path = free_name(path)
        self.path = path
        """Where it records: ``path``, or the first free ``<stem>.<k>.mcap`` (a recording is never overwritten)."""
        self.root = f"swarmsense/{mission_id}"
        self._stream: BinaryIO = path.open("wb")
        self._writer = Writer(self._stream, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile="", library="swarmsense")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self._flushed = time.monotonic()
        self.messages = 0
        self.unreadable = 0

    # ------------------------------------------------------------------ writing
    def _schema(self, name: str, schema: dict[str, Any]) -> int:
        found = self._schemas.get(name)
        if found is None:
            found = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._schemas[name] = found
        return found

    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> int:
        found = self._channels.get(topic)
        if found is None:
            found = self._writer.register_channel(topic, "json", self._schema(schema_name, schema))
            self._channels[topic] = found
        return found

    def _write(self, topic: str, schema_name: str, schema: dict[str, Any], message: dict[str, Any], publish_ns: int):
        channel = self._channel(topic, schema_name, schema)
        self._sequence += 1
        log_ns = time.time_ns()
        data = json.dumps(message, separators=(",", ":")).encode()
        self._writer.add_message(channel, log_time=log_ns, data=data, publish_time=publish_ns, sequence=self._sequence)
        self.messages += 1
        self.tick()

    def add(self, key: str, value: bytes | bool) -> None:
        now_ns = time.time_ns()
        if isinstance(value, bool):
            message = {"agent": agent_of(key), "key": key, "alive": value}
            self._write(f"{self.root}/membership", "swarmsense.Membership", MEMBERSHIP, message, now_ns)
            return
        try:
            envelope = decode(value)
        except EnvelopeError as exc:
            self.unreadable += 1  # kept, on a channel of its own: the key's channel has its schema
            message = {"key": key, "error": str(exc)}
            self._write(f"{self.root}/unreadable", "swarmsense.Unreadable", UNREADABLE, message, now_ns)
            return
        body = envelope.body
        parsed = parse(key)
        kind = "" if parsed is None else parsed.kind
        publish_ns = now_ns  # (an envelope carries no clock of its sender: when it came is when it was put)
        jpeg = body.get("jpeg")
        if kind == "frame" and isinstance(jpeg, bytes):
            sec, nsec = divmod(publish_ns, 1_000_000_000)
            image = {
                "timestamp": {"sec": sec, "nsec": nsec},
                "frame_id": f"drone-{envelope.sender}",
                "data": base64.b64encode(jpeg).decode("ascii"),
                "format": "jpeg",
            }
            self._write(key, "foxglove.CompressedImage", COMPRESSED_IMAGE, image, publish_ns)
            info = {k: v for k, v in body.items() if k != "jpeg"}
            message = {"sender": envelope.sender, "run": envelope.run, "body": _plain(info)}
            self._write(f"{key}/info", "swarmsense.Envelope", _ENVELOPE, message, publish_ns)
            return
        if kind == "records":
            body = _records_text(body)  # an agent's folder as text a person (and Foxglove) can read
        message = {"sender": envelope.sender, "run": envelope.run, "body": _plain(body)}
        self._write(key, f"swarmsense.{kind.capitalize()}", _ENVELOPE, message, publish_ns)

    def tick(self) -> None:
        """Flush to disk once a second (``watch`` calls it while nothing arrives, too)."""
        if time.monotonic() - self._flushed >= FLUSH_S:
            self._stream.flush()
            self._flushed = time.monotonic()

    def close(self) -> None:
        self._writer.finish()
        self._stream.close()


# ---------------------------------------------------------------------- reading
def read_recording(path: Path) -> Iterator[tuple[str, str, int, int, dict[str, Any]]]:
    """(topic, schema name, log time ns, publish time ns, message) of every message in the file.

    Reads record by record (the stream reader: the non-seeking reader yields nothing of a file
    without its end): a file cut short by a hard kill yields what it holds and stops.
    """
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    channel_schema: dict[int, int] = {}
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    topics[record.id] = record.topic
                    channel_schema[record.id] = record.schema_id
                elif isinstance(record, Message):
                    schema = schemas.get(channel_schema.get(record.channel_id, 0), "")
                    yield (
                        topics.get(record.channel_id, ""),
                        schema,
                        record.log_time,
                        record.publish_time,
                        json.loads(record.data),
                    )
        except (McapError, EOFError, ValueError):
            return  # a truncated last record: what came before is what there is


def recorded_messages(path: Path) -> Iterator[tuple[str, str, int, dict[str, Any]]]:
    """(topic, schema name, log time ns, message) of ``path``, each cell picture put back together.

    A picture is recorded as a ``foxglove.CompressedImage`` followed by its ``.../frame/info``;
    here the two come out as one message on ``.../frame`` whose body has the JPEG bytes in ``jpeg``
    (and the image record itself is not yielded).
    """
    image: bytes | None = None
    for topic, schema, log_ns, _, message in read_recording(path):
        if schema == "foxglove.CompressedImage":
            image = base64.b64decode(message.get("data", ""))
        elif topic.endswith("/frame/info"):
            if image is not None:
                body = {**message.get("body", {}), "jpeg": image}
                yield topic.removesuffix("/info"), schema, log_ns, {**message, "body": body}
            image = None
        else:
            yield topic, schema, log_ns, message
