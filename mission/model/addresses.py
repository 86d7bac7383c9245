"""Where a fleet's drones are: the addresses file (``swarmsense emulate --addresses FILE``).

An emulated drone whose ``host`` the mission leaves out gets its address and port only when its
fleet starts (``drivers.loopback``). The emulator then writes one object per drone, once every
drone listens, and everything that must reach the drones reads it: the agents
(``agent --addresses``), ``launch`` (which keeps it in the run folder), a stock Tello program.

Each object: ``id``, ``model``, ``host``, ``command_port`` (where the drone takes SDK commands),
``state_port`` and ``video_port`` (where it sends its state packets and video, on the address it
last heard from, until told ``port <state> <video>``: what a stock djitellopy program binds).
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from swarmsense.mission.model.mission_file import Mission, MissionError

DRONE_MODEL = "tello-edu"


class DroneAddress(BaseModel):
    """One drone of the file."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: int = Field(ge=0, le=65535)
    model: str = DRONE_MODEL
    host: str = Field(min_length=1, max_length=253)
    command_port: int = Field(ge=1, le=65535)
    state_port: int = Field(ge=1, le=65535)
    video_port: int = Field(ge=1, le=65535)


def write_addresses(path: Path, addresses: list[DroneAddress]) -> None:
    """The file, whole or not at all (written beside, then renamed: a reader never sees half of it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps([a.model_dump() for a in addresses], indent=1) + "\n", encoding="utf-8")
    part.replace(path)


def read_addresses(path: Path) -> list[DroneAddress]:
    """The file's drones; ``MissionError`` names the file and what is wrong with it."""
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise MissionError(f"{path}: cannot read the addresses file ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise MissionError(f"{path}: not JSON: {exc}") from None
    if not isinstance(rows, list):
        raise MissionError(f"{path}: expected a list of drones, one object each")
    found = []
    for k, row in enumerate(rows):
        try:
            found.append(DroneAddress.model_validate(row))
        except ValidationError as exc:
            error = exc.errors()[0]
            field = ".".join(str(p) for p in error["loc"]) or "(drone)"
            raise MissionError(f"{path}: drone [{k}].{field}: {error['msg']}") from None
    return found


def with_addresses(mission: Mission, addresses: list[DroneAddress]) -> Mission:
    """The mission with each listed drone's host and SDK port as the file says (drones it does not list
    keep theirs). A listed drone the mission's fleet does not have is an error: the file is another fleet's."""
    by_id = {a.id: a for a in addresses}
    strangers = sorted(set(by_id) - set(mission.fleet.ids))
    if strangers:
        raise MissionError(
            f"addresses: drone {strangers[0]} is not in mission {mission.mission.id!r}'s fleet {mission.fleet.ids}"
        )
    return placed_at(mission, {a.id: (a.host, a.command_port) for a in addresses})


def placed_at(mission: Mission, places: dict[int, tuple[str, int]]) -> Mission:
    """The mission with drone ``k`` at host and SDK port ``places[k]`` (the others as they were)."""
    drones = [
        d if (place := places.get(d.id)) is None else d.model_copy(update={"host": place[0], "sdk_port": place[1]})
        for d in mission.fleet.drones
    ]
    return mission.model_copy(update={"fleet": mission.fleet.model_copy(update={"drones": drones})})


def unplaced(mission: Mission, drones: list[int] | None = None) -> list[int]:
    """The drones (of ``drones``, default the fleet) with no host yet: they need an addresses file."""
    wanted = mission.fleet.ids if drones is None else drones
    return [d for d in wanted if mission.fleet.entry(d).host is None]
