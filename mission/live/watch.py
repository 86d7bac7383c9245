"""``swarmsense watch``: join a mission's mesh read-only and show the live swarm; and
``swarmsense replay``: put a recorded run's telemetry back on a mesh (to watch it again, or
to test the dashboard without drones).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from swarmsense.mission.live.dashboard import Dashboard
from swarmsense.mission.live.mcap_recording import McapRecorder, recorded_messages
from swarmsense.mission.live.web import WebAddress, WebView
from swarmsense.mission.results.records import RecordWriter, read_records
from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.config import MeshConfig
from swarmsense.transport.envelope import EnvelopeError, decode, pack
from swarmsense.transport.folder_receipts import Receipts
from swarmsense.transport.keys import KeySpace, parse


def subscribe_swarm(mesh: Mesh, keys: KeySpace, inbox: Inbox) -> None:
    """What the dashboard reads: every drone's telemetry, events and cell pictures, and membership."""
    mesh.subscribe(f"{keys.root}/drone/*/telemetry", inbox)
    mesh.subscribe(f"{keys.root}/drone/*/event", inbox)
    mesh.subscribe(f"{keys.root}/drone/*/frame", inbox)
    mesh.watch_liveliness(keys.alive_all, inbox)


@dataclass(frozen=True)
class WatchOptions:
    """How ``watch`` follows a mission (its command-line flags)."""

    duration: float | None = None
    """Seconds to follow (None: until stopped)."""
    refresh_hz: float = 4.0
    live: bool = True
    """Redraw the view in place (False: only the final snapshot)."""
    record: Path | None = None
    web: WebAddress | None = None


async def watch(
    mission_id: str, config: MeshConfig, console: Console, options: WatchOptions | None = None
) -> Dashboard:
    """Follow the mission until ``options.duration`` seconds passed (or forever); returns the final state.

    ``record``: every message received is appended to this file as it arrives (a cloud-side
    recording of a deployment): MCAP if its name ends in ``.mcap`` (``McapRecorder``, with the
    plans and the operator's commands too), else JSON lines (``recording`` records, ``Recorder``).
    ``web``: where the browser view (``WebView``) served meanwhile on this loop.
    """
    options = options or WatchOptions()
    record, web = options.record, options.web
    dashboard = Dashboard(mission_id)
    site = WebView.at(dashboard, web) if web is not None else None
    if site is not None:
        await site.start()  # (a port in use fails here, before anything else started)
        console.print(f"web view: {site.url}", markup=False, highlight=False)
    recorder = open_recorder(record, mission_id) if record is not None else None

    def take(key: str, value: bytes | bool) -> None:
        if isinstance(value, bool) or key.endswith(DASHBOARD_KINDS):
            dashboard.feed(key, value)
            if site is not None:
                site.notify(key, value)
        if recorder is not None:
            recorder.add(key, value)

    try:
        await _follow(dashboard, config, console, options, recorder, take)
    finally:
        if recorder is not None:
            recorder.close()
        if site is not None:
            await site.stop()
    return dashboard


async def _follow(
    dashboard: Dashboard,
    config: MeshConfig,
    console: Console,
    options: WatchOptions,
    recorder: Recorder | McapRecorder | None,
    take: Callable[[str, bytes | bool], None],
) -> None:
    """The mesh side of ``watch``: subscribe, take every message as it comes, redraw, flush."""
    duration, refresh_hz, live = options.duration, options.refresh_hz, options.live
    loop = asyncio.get_running_loop()
    end = None if duration is None else loop.time() + duration
    async with await Mesh.open(config) as mesh:
        inbox = mesh.inbox()
        subscribe_swarm(mesh, dashboard.keys, inbox)
        receipts = Receipts(dashboard.keys) if isinstance(recorder, McapRecorder) else None
        if receipts is not None:
            mesh.subscribe(f"{dashboard.keys.root}/drone/*/plan", inbox)
            mesh.subscribe(f"{dashboard.keys.root}/drone/*/records", inbox)
            mesh.subscribe(dashboard.keys.control, inbox)
        view = (
            Live(dashboard.render(), console=console, refresh_per_second=refresh_hz, transient=False) if live else None
        )
        with view if view is not None else contextlib.nullcontext():
            next_draw = loop.time()
            while end is None or loop.time() < end:
                timeout = 0.05 if end is None else max(0.0, min(0.05, end - loop.time()))
                with contextlib.suppress(TimeoutError):
                    item: tuple[str, bytes | bool] | None = await inbox.get(timeout)
                    while item is not None:
                        take(*item)
                        if receipts is not None:
                            receipts.answer(mesh, *item)  # (the agents wait for it before they end)
                        item = inbox.get_nowait()
                if recorder is not None:
                    recorder.tick()
                if view is not None and loop.time() >= next_draw:
                    view.update(dashboard.render())
                    next_draw = loop.time() + 1.0 / refresh_hz


DASHBOARD_KINDS = ("/telemetry", "/event", "/frame")
"""The keys the dashboard reads (and membership); a recording may hold more."""


def open_recorder(path: Path, mission_id: str) -> Recorder | McapRecorder:
    """MCAP for a name ending in ``.mcap``, JSON lines for any other."""
    return McapRecorder(path, mission_id) if path.suffix == ".mcap" else Recorder(path)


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

    def tick(self) -> None:
        """(Every line is flushed as it is written.)"""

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
    messages = [
        (wall, (keys.telemetry if kind == "telemetry" else keys.event)(drone), pack(mission_id, run, 0, drone, body))
        for wall, kind, drone, run, body in recorded_samples(run_dir)
    ]
    return await _put_paced(mesh, messages, speed)


async def _put_paced(mesh: Mesh, messages: list[tuple[float, str, bytes]], speed: float) -> int:
    """Put (seconds, key, payload) on the mesh at the pace of their seconds / ``speed``."""
    if not messages:
        return 0
    first = messages[0][0]
    started = time.monotonic()
    for when, key, payload in messages:
        delay = (when - first) / speed - (time.monotonic() - started)
        if delay > 0:
            await asyncio.sleep(delay)
        mesh.put(key, payload)
    return len(messages)


def recording_messages(path: Path) -> list[tuple[float, str, bytes | bool]]:
    """(seconds, key, payload) of a ``watch --record`` file, MCAP or JSON lines, as put on the mesh.

    Envelopes are packed again from the recorded sender, run and body (a frame's JPEG from its
    ``foxglove.CompressedImage`` and the ``frame/info`` after it); membership comes back as the
    liveliness it was. What was unreadable when recorded stays out.
    """
    out: list[tuple[float, str, bytes | bool]] = []
    if path.suffix == ".mcap":
        for topic, schema, log_ns, message in recorded_messages(path):
            parsed = parse(topic)
            mission = "" if parsed is None else parsed.mission
            t = log_ns / 1e9
            if schema == "swarmsense.Membership":
                out.append((t, message["key"], bool(message["alive"])))
            elif "body" in message:
                out.append((t, topic, pack(mission, message["run"], 0, message["sender"], message["body"])))
        return out
    for record in read_records(path):
        if record.get("event") != "recording" or "error" in record:
            continue
        key = record["key"]
        if "alive" in record:
            out.append((record["monotonic"], key, bool(record["alive"])))
            continue
        body = {
            (name.removesuffix("_base64") if name.endswith("_base64") else name): (
                base64.b64decode(value) if name.endswith("_base64") else value
            )
            for name, value in record["body"].items()
        }
        parsed = parse(key)
        if parsed is None:
            continue  # (a recorder writes only keys of the mission's key-space)
        mission = parsed.mission
        out.append((record["monotonic"], key, pack(mission, record["run"], 0, record["sender"], body)))
    return out


async def replay_recording(path: Path, mesh: Mesh, speed: float = 1.0) -> int:
    """Put a recording's messages back on the mesh with their original pacing / ``speed``.

    Membership cannot be put back (it is the agents' own liveliness): it is left out, and so are
    the agents' folders (``records``: what ``report --recording`` reads, not the live view).
    """
    messages = [
        (t, key, payload)
        for t, key, payload in recording_messages(path)
        if isinstance(payload, bytes) and not key.endswith("/records")
    ]
    return await _put_paced(mesh, messages, speed)
