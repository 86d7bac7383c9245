"""``swarmsense watch``: join a mission's mesh read-only and show the live swarm; and
``swarmsense replay``: put a recorded run's telemetry back on a mesh (to watch it again, or
to test the dashboard without drones).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from swarmsense.mission.live.dashboard import Dashboard
from swarmsense.mission.results.records import RecordWriter, read_records
from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.config import MeshConfig
from swarmsense.transport.envelope import EnvelopeError, decode, pack
from swarmsense.transport.keys import KeySpace


def subscribe_swarm(mesh: Mesh, keys: KeySpace, inbox: Inbox) -> None:
    """What the dashboard reads: every drone's telemetry, events and cell pictures, and membership."""
    mesh.subscribe(f"{keys.root}/drone/*/telemetry", inbox)
    mesh.subscribe(f"{keys.root}/drone/*/event", inbox)
    mesh.subscribe(f"{keys.root}/drone/*/frame", inbox)
    mesh.watch_liveliness(keys.alive_all, inbox)


async def watch(
    mission_id: str,
    config: MeshConfig,
    console: Console,
    duration: float | None = None,
    refresh_hz: float = 4.0,
    live: bool = True,
    record: Path | None = None,
) -> Dashboard:
    """Follow the mission until ``duration`` seconds passed (or forever); returns the final state.

    ``record``: every message received is appended to this JSON-lines file as it arrives (a
    cloud-side recording of a deployment: ``recording`` records, see ``Recorder``).
    """
    dashboard = Dashboard(mission_id)
    recorder = Recorder(record) if record is not None else None

    def take(key: str, value: bytes | bool) -> None:
        dashboard.feed(key, value)
        if recorder is not None:
            recorder.add(key, value)

    loop = asyncio.get_running_loop()
    end = None if duration is None else loop.time() + duration
    async with await Mesh.open(config) as mesh:
        inbox = mesh.inbox()
        subscribe_swarm(mesh, dashboard.keys, inbox)
        view = (
            Live(dashboard.render(), console=console, refresh_per_second=refresh_hz, transient=False) if live else None
        )
        with view if view is not None else contextlib.nullcontext():
            next_draw = loop.time()
            while end is None or loop.time() < end:
                timeout = 0.05 if end is None else max(0.0, min(0.05, end - loop.time()))
                with contextlib.suppress(TimeoutError):
                    key, value = await inbox.get(timeout)
                    take(key, value)
                    while (item := inbox.get_nowait()) is not None:
                        take(*item)
                if view is not None and loop.time() >= next_draw:
                    view.update(dashboard.render())
                    next_draw = loop.time() + 1.0 / refresh_hz
    if recorder is not None:
        recorder.close()
    return dashboard


class Recorder:
    """Appends what ``watch`` receives to a JSON-lines file, one flushed line per message.

    A line is ``{"event": "recording", "time", "monotonic", "key", "sender", "run", "body"}``
    (``alive`` instead of the envelope fields for a membership change); a message that does
    not decode is recorded with its ``error`` only (never lost silently, never a crash). Binary
    fields (a frame's ``jpeg``) are kept as base64 text under the field's name + ``_base64``.
    """

    def __init__(self, path: Path) -> None:
        self.writer = RecordWriter(path)

    def add(self, key: str, value: bytes | bool) -> None:
        if isinstance(value, bool):
            self.writer.write("recording", key=key, alive=value)
            return
        try:
            envelope = decode(value)
        except EnvelopeError as exc:
            self.writer.write("recording", key=key, error=str(exc))
            return
        body = {
            (f"{name}_base64" if isinstance(value, bytes) else name): (
                base64.b64encode(value).decode("ascii") if isinstance(value, bytes) else value
            )
            for name, value in envelope.body.items()
        }
        try:
            self.writer.write("recording", key=key, sender=envelope.sender, run=envelope.run, body=body)
        except TypeError as exc:  # bytes deeper in the body (not JSON): keep that it came, and from whom
            self.writer.write("recording", key=key, sender=envelope.sender, run=envelope.run, error=str(exc))

    def close(self) -> None:
        self.writer.close()


def recorded_samples(run_dir: Path) -> list[tuple[float, str, int, int, dict[str, Any]]]:
    """(wall time, kind, drone, run, body) of every telemetry sample and flight event of a run folder."""
    samples = []
    agents = run_dir / "agents"
    for records in sorted(agents.glob("agent-*/records.jsonl")):
        for rec in read_records(records):
            if rec["event"] == "telemetry":
                kind = "telemetry"
            elif rec["event"] == "flight-event":
                kind = "event"
            else:
                continue
            body = {k: v for k, v in rec.items() if k not in ("event", "time", "monotonic", "run", "drone")}
            samples.append((rec["time"], kind, int(rec["drone"]), int(rec.get("run", 1)), body))
    samples.sort(key=lambda s: s[0])
    return samples


async def replay(run_dir: Path, mesh: Mesh, mission_id: str, speed: float = 1.0) -> int:
    """Publish a run's recorded telemetry and events with their original pacing / ``speed``."""
    keys = KeySpace(mission_id)
    samples = recorded_samples(run_dir)
    if not samples:
        return 0
    first = samples[0][0]
    started = time.monotonic()
    for wall, kind, drone, run, body in samples:
        delay = (wall - first) / speed - (time.monotonic() - started)
        if delay > 0:
            await asyncio.sleep(delay)
        key = keys.telemetry(drone) if kind == "telemetry" else keys.event(drone)
        mesh.put(key, pack(mission_id, run, 0, drone, body))
    return len(samples)
