"""A drone's telemetry: where a sample goes (its records and the mesh), in one place.

Apart from the flying phase so that an agent that only plans (its samples say "planning")
imports none of the flight's modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from swarmsense.mission.results.records import RecordWriter
from swarmsense.transport.bridge import Mesh
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace


@dataclass(frozen=True)
class Outlet:
    """Where a drone's telemetry goes: the mesh (its key-space) and the drone's own records."""

    mesh: Mesh
    keys: KeySpace
    writer: RecordWriter


def send_telemetry(outlet: Outlet, run: int, drone: int, body: dict[str, Any]) -> None:
    """One telemetry sample of ``drone``: into its records, and onto the mesh for watchers."""
    outlet.writer.write("telemetry", run=run, drone=drone, **body)
    outlet.mesh.put(outlet.keys.telemetry(drone), pack(outlet.keys.mission, run, 0, drone, body))
