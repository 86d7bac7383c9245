"""A recorder's receipt of an agent's folder: does it hold every byte and file the agent sent?

The agent's records feed (``mission/swarm/records_feed.py``) ends with an ``end`` batch giving
the size of its ``records.jsonl`` and the names of its files; a recorder (``launch``,
``watch --record``) that took the feed's batches answers it on ``drone/<id>/receipt`` with
``{"end": <the end batch's seq>, "complete": bool, "holes": [[from, to], ...], "missing": [names]}``
(16 of each at most), and to the first batch it sees of each agent with ``{"hello": true}``: then
the agent knows that a recorder follows it, and waits for the receipt of its last batch. Here in
``transport`` because both sides use it and neither may import the other's layer.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

from swarmsense.transport.bridge import Mesh
from swarmsense.transport.envelope import EnvelopeError, decode, pack
from swarmsense.transport.keys import KeySpace, parse


@dataclass
class _Held:
    """What a recorder holds of one agent's folder: byte ranges of ``records.jsonl``, file names."""

    ranges: list[tuple[int, int]] = field(default_factory=list)
    files: set[str] = field(default_factory=set)

    def add(self, start: int, stop: int) -> None:
        merged: list[tuple[int, int]] = []
        for a, b in sorted([*self.ranges, (start, stop)]):
            if merged and a <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(merged[-1][1], b))
            else:
                merged.append((a, b))
        self.ranges = merged

    def holes(self, size: int) -> list[tuple[int, int]]:
        """The ranges of ``[0, size)`` not held."""
        out, at = [], 0
        for a, b in self.ranges:
            if a > at:
                out.append((at, min(a, size)))
            at = max(at, b)
            if at >= size:
                break
        if at < size:
            out.append((at, size))
        return [(a, b) for a, b in out if a < b]


class Receipts:
    """A recorder's side of the feed: what each agent's batches held, and a receipt for each ``end``.

    Pure: ``take`` returns the (key, payload) to put, or None; the recorder's shell puts it. A
    batch that is no batch (or another mission's, or put under another drone's key) is ignored:
    the recording keeps it, and the rebuild counts it.
    """

    def __init__(self, keys: KeySpace) -> None:
        self.keys = keys
        self.held: dict[int, _Held] = {}

    def take(self, key: str, value: bytes | bool) -> tuple[str, bytes] | None:
        parsed = parse(key)
        if isinstance(value, bool) or parsed is None or parsed.kind != "records" or parsed.agent is None:
            return None
        try:
            envelope = decode(value)
        except EnvelopeError:
            return None
        body, drone = envelope.body, parsed.agent
        at, text, files, seq = body.get("at"), body.get("text"), body.get("files"), body.get("seq")
        wrong = envelope.mission != self.keys.mission or envelope.sender != drone
        if wrong or not isinstance(at, int) or not isinstance(text, bytes) or not isinstance(files, dict):
            return None
        first = drone not in self.held
        held = self.held.setdefault(drone, _Held())
        if text:
            held.add(at, at + len(text))
        held.files.update(str(name) for name in files)
        end = body.get("end")
        if not isinstance(end, dict) or not isinstance(end.get("size"), int) or not isinstance(seq, int):
            return (self.keys.receipt(drone), pack(self.keys.mission, 0, 0, 0, {"hello": True})) if first else None
        listed = end.get("files")
        names = listed if isinstance(listed, list) else []
        holes = held.holes(end["size"])
        missing = [str(n) for n in names if str(n) not in held.files]
        receipt = {"end": seq, "complete": not holes and not missing, "holes": holes[:16], "missing": missing[:16]}
        return self.keys.receipt(drone), pack(self.keys.mission, 0, 0, 0, receipt)

    def answer(self, mesh: Mesh, key: str, value: bytes | bool) -> None:
        """``take``, and put the receipt it gives (a session closing under it loses only the receipt)."""
        receipt = self.take(key, value)
        if receipt is not None:
            with contextlib.suppress(Exception):
                mesh.put(*receipt)
