"""An agent's folder on the mesh: its records and its small files, for a recorder elsewhere.

On one machine the launcher reads every agent's ``agent-<id>/`` folder when the processes
end. In a deployment the agents write theirs on their own devices, and the cloud has only
what came over the mesh. So each agent also puts its folder on ``drone/<id>/records`` as it
grows: every line of ``records.jsonl`` (through the writer's ``tee``) and the newest text of
each JSON file beside it (``plans.json``, ``plans-run<r>.json``, ``selection.json``,
``flight.json``, looked at once a batch by size and modification time), in batches about once
a second, numbered from 0, as UTF-8 bytes, each with its place in the file (``at``, bytes). As
its mesh closes, the agent sends the whole folder once more (``sweep``), which fills in any
batch lost on the way, and ends with an ``end`` batch (the size of ``records.jsonl`` and the
names of the files). A recorder answers that on ``drone/<id>/receipt``
(``transport.folder_receipts``): whether it holds every byte and file; the agent sends the folder
again while a recorder says it does not (``RECEIPT_TRIES`` times at most, ``RECEIPT_S`` for each
receipt, no second try for a recorder that said nothing). A recorder says hello to the first
batch it sees of a feed; without one the agent waits ``HELLO_S`` only.
Batches of 3 kB and more once went missing on a loaded host, ``BLOCK`` and reliable as they are:
Zenoh handed them to its shared memory, which a busy receiver drops silently (a CI run and a chaos
run each lost one agent's large batches, sweeps included, while its telemetry came through); the
mesh now keeps shared memory off (``transport.config``). A recorder (``watch --record``,
``launch``) keeps the batches in the MCAP file; ``swarmsense report --recording`` writes the
folders back (``live.rebuild``), and a hole in a file's text that no sweep filled says what was
lost (an agent killed before it).

Only what the agent writes anyway goes out: its telemetry lines are the same samples as the
telemetry key, about 600 bytes each at ``telemetry_hz``, which roughly doubles an agent's
telemetry traffic; the EPOS records of a round are a few kB (the root's, with the global
response, ~20 kB).
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Any

from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.envelope import EnvelopeError, decode, pack
from swarmsense.transport.keys import KeySpace

FLUSH_S = 1.0
"""Real seconds between two batches (a batch goes out sooner once it holds ``BATCH_BYTES``)."""
BATCH_BYTES = 60 * 1024
"""Text per batch at most, and per mirrored file: under the envelope's 64 kB binary field (its text
fields are capped at 1 kB, so lines and files go as UTF-8 bytes)."""
RECEIPT_S = 1.0
"""Real seconds the agent waits for a recorder's receipt of its last batch (a round trip takes ms;
none in that time: the recorder is gone, and the agent ends)."""
HELLO_S = 0.3
"""Real seconds an agent ending waits for a recorder's hello it has not had (none: no recorder)."""
RECEIPT_TRIES = 3
"""Times the agent sends its whole folder at most while a recorder says it misses some of it."""
LINK_BACK_S = 20.0
"""Real seconds an agent that is not being stopped goes on asking a recorder it heard before and
that fell silent (its end batch again each ``RECEIPT_S``): a cut uplink. A site of the three-host
demo can end its mission while cut off from the cloud (chaos seeds 4500 and 4501: cuts of 9 and
13 s), and its routers' link comes back a lease and a reconnect period (4 s) after the restore."""


class RecordsFeed:
    """One drone's folder, fed line by line and put on the mesh in numbered batches."""

    def __init__(self, keys: KeySpace, drone: int, folder: Path) -> None:
        self.keys = keys
        self.drone = drone
        self.folder = folder
        self.mesh: Mesh | None = None
        """Set by ``open`` once the mesh is; lines written before wait for it (the plans come first)."""
        self._receipts: Inbox | None = None
        self._heard_recorder = False
        """Whether a recorder answered any batch of this feed (then its last one is worth a wait)."""
        self.seq = 0
        """The next batch's number."""
        self.failed_puts = 0
        """Batches the mesh refused (counted; the flight goes on, and the folder is on disk)."""
        self.kept_local: list[str] = []
        """Files too big to go out (over ``BATCH_BYTES``: none are, in practice)."""
        self._lines: list[bytes] = []
        self._size = 0
        records = folder / "records.jsonl"
        self._at = records.stat().st_size if records.is_file() else 0
        """Where in ``records.jsonl`` the lines waiting to go begin (bytes; the writer appends)."""
        self._files: dict[str, tuple[int, int]] = {}
        """Each mirrored file's (size, mtime_ns) as last sent."""
        self.receipt = "none"
        """How the folder's delivery ended: ``complete`` (a recorder holds it all), ``incomplete``
        (it still missed some after every try), ``no receipt`` or ``no recorder``."""

    def open(self, mesh: Mesh) -> None:
        """Start putting batches on ``mesh``, and listen for a recorder's receipts."""
        self.mesh = mesh
        self._receipts = mesh.inbox()
        mesh.subscribe(self.keys.receipt(self.drone), self._receipts)
        self.flush()

    def line(self, text: str) -> None:
        """A line of ``records.jsonl`` (the writer's ``tee``); one longer than a batch goes in pieces."""
        data = text.encode("utf-8")
        for start in range(0, len(data), BATCH_BYTES):
            piece = data[start : start + BATCH_BYTES]
            if self._size + len(piece) > BATCH_BYTES:
                self.flush()
            self._lines.append(piece)
            self._size += len(piece)

    def _changed_files(self) -> dict[str, bytes]:
        changed: dict[str, bytes] = {}
        for path in sorted(self.folder.glob("*.json")):
            try:
                stat = path.stat()
                if self._files.get(path.name) == (stat.st_size, stat.st_mtime_ns):
                    continue
                data = path.read_bytes()
            except OSError:
                continue  # being replaced right now: the next batch has it
            self._files[path.name] = (stat.st_size, stat.st_mtime_ns)
            if len(data) > BATCH_BYTES:
                self.kept_local.append(f"{path.name} ({len(data)} bytes)")
                continue
            changed[path.name] = data
        return changed

    def flush(self) -> None:
        """Put what came since the last batch (nothing if nothing did); before the mesh is open, keep it."""
        if self.mesh is None:
            return
        files = self._changed_files()
        if not self._lines and not files:
            return
        together: dict[str, bytes] = {}
        for name in list(files):
            if sum(map(len, together.values())) + len(files[name]) <= 2 * BATCH_BYTES:
                together[name] = files.pop(name)
        batch: list[bytes] = []
        for piece in self._lines:  # (more than a batch only if the mesh opened late)
            if batch and sum(map(len, batch)) + len(piece) > BATCH_BYTES:
                self._put(self._at, b"".join(batch), {})
                self._at += sum(map(len, batch))
                batch = []
            batch.append(piece)
        self._put(self._at, b"".join(batch), together)
        self._at += sum(map(len, batch))
        self._lines, self._size = [], 0
        for name, data in files.items():  # (the envelope holds 256 kB: the rest go one by one)
            self._put(self._at, b"", {name: data})

    def sweep(self) -> None:
        """All of ``records.jsonl`` and every file once more (the agent's last act before its mesh closes).

        A batch lost on the way (a link cut, a recorder that joined late) is filled in: the reader
        places text by its offset in the file. A few MB at most, for a long real flight.
        """
        self.flush()
        if self.mesh is None:
            return
        self._files.clear()
        files = self._changed_files()
        path = self.folder / "records.jsonl"
        try:
            data = path.read_bytes()[: self._at]  # (what was fed; a line being written stays out)
        except OSError:
            data = b""
        at = 0
        while at < len(data):
            end = data.rfind(b"\n", at, at + BATCH_BYTES) + 1 or min(len(data), at + BATCH_BYTES)
            self._put(at, data[at:end], {})
            at = end
        for name, text in files.items():
            self._put(self._at, b"", {name: text})

    def _put(self, at: int, text: bytes, files: dict[str, bytes], end: dict[str, Any] | None = None) -> None:
        body: dict[str, Any] = {"seq": self.seq, "at": at, "text": text, "files": files}
        if end is not None:
            body["end"] = end
        assert self.mesh is not None
        self.seq += 1
        try:
            self.mesh.put(self.keys.records(self.drone), pack(self.keys.mission, 0, 0, self.drone, body))
        except Exception:  # (a session closing under it): the records are on disk; the sweep may resend them
            self.failed_puts += 1

    async def _recorder_listens(self) -> bool:
        """Whether a recorder follows this feed: it says so on its first batch (``hello``; waited
        for ``HELLO_S`` at most, for a feed that only began). Not a publisher's matching status:
        under a deployment's access control only the first batch of a declared publisher reached
        the cloud (the three-host demo's recording had seq 0 alone)."""
        assert self._receipts is not None
        while self._receipts.get_nowait() is not None:
            self._heard_recorder = True
        if not self._heard_recorder:
            with contextlib.suppress(TimeoutError):
                await self._receipts.get(HELLO_S)
                self._heard_recorder = True
        return self._heard_recorder

    async def confirm(self, patient: bool = False) -> str:
        """After ``sweep``: the ``end`` batch, and the folder again while a recorder misses some of it.

        Bounded: ``RECEIPT_TRIES`` waits of ``RECEIPT_S`` at most, none where no recorder said hello.
        A recorder that says nothing is gone (its launcher killed, say), or cut off: a ``patient``
        agent (one not being stopped) asks it again for ``LINK_BACK_S`` before it gives up.
        Writes no record (a line written now would not reach the recorder): ``receipt`` says how it went.
        """
        if self.mesh is None or self._receipts is None:
            return self.receipt
        self.receipt = "no recorder"
        loop = asyncio.get_running_loop()
        give_up = loop.time() + (LINK_BACK_S if patient else 0.0)
        attempt = 0
        while attempt < RECEIPT_TRIES:
            if not await self._recorder_listens():
                return self.receipt
            if attempt:
                self.sweep()
            end_seq = self.seq
            names = sorted(n for n, _ in self._files.items() if n not in self._too_big())
            self._put(self._at, b"", {}, end={"size": self._at, "files": names})
            complete = await self._receipt_for(end_seq)
            if complete:
                self.receipt = "complete"
                return self.receipt
            if complete is None:
                self.receipt = "no receipt"
                if loop.time() >= give_up:
                    return self.receipt
                continue  # (the end batch again; its receipt says what the silence lost)
            self.receipt = "incomplete"
            attempt += 1
        return self.receipt

    def _too_big(self) -> set[str]:
        return {entry.split(" ", 1)[0] for entry in self.kept_local}

    async def _receipt_for(self, end_seq: int) -> bool | None:
        """The first receipt of the ``end`` batch ``end_seq``: whether it was complete (None: none came)."""
        assert self._receipts is not None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + RECEIPT_S
        while (left := deadline - loop.time()) > 0:
            try:
                _, value = await self._receipts.get(left)
            except TimeoutError:
                return None
            self._heard_recorder = True
            with contextlib.suppress(EnvelopeError):
                body = decode(value).body
                if body.get("end") == end_seq and isinstance(body.get("complete"), bool):
                    return bool(body["complete"])
        return None

    async def run(self) -> None:
        """Flush every ``FLUSH_S`` until cancelled (the agent flushes once more before its mesh closes)."""
        while True:
            await asyncio.sleep(FLUSH_S)
            self.flush()
