"""``fleet scan --write MISSION``: the drones found put into a mission file's ``[[fleet.drones]]``.

Only the drones of the file change; its other lines, comments included, stay as they are
(``tomlkit``, a style-preserving TOML editor, does the edit).
The drones are listed in serial order. A serial the file knows keeps its id and everything
else its table says (pad, airspace, ports): only its host is updated. A table without a
serial whose host answered takes that drone's serial. A new serial gets the smallest id not
in use. A drone of the file that was not found stays (the check will say it is missing).
"""

from __future__ import annotations

from pathlib import Path

import tomlkit
import tomlkit.items

from swarmsense.drivers.base import ACCESS_POINT
from swarmsense.mission.model.mission_file import DroneEntry, Mission, Network, load_mission


def network_of(host: str, known: Network) -> Network:
    """The network mode of a drone found at ``host``: at its own access point's address "ap", on
    another network "station" (``fleet station`` put it there); an emulator on loopback keeps ``known``."""
    if host == ACCESS_POINT:
        return "ap"
    return known if host.startswith("127.") else "station"


def merged_fleet(mission: Mission, found: list[tuple[str, str]]) -> list[DroneEntry]:
    """The file's drones and the ``(host, serial)`` found, as the new ``fleet.drones``. A drone found
    that the file knows (by serial, else by host) keeps its table; one it does not takes the first
    table with neither (an emulated drone's, its host left out: its id, pad and ports), else a new id."""
    entries = [e.model_copy() for e in mission.fleet.drones]
    by_serial = {e.serial: e for e in entries if e.serial is not None}
    by_host = {e.host: e for e in entries if e.serial is None and e.host is not None}
    free = sorted((e for e in entries if e.serial is None and e.host is None), key=lambda e: e.id)
    used = {e.id for e in entries}
    for host, serial in sorted(found, key=lambda pair: pair[1]):
        known = by_serial.get(serial)
        if known is None and host in by_host:
            known = by_host.pop(host)
        if known is None and free:
            known = free.pop(0)
        if known is not None:
            known.serial = serial
            known.host, known.network = host, network_of(host, known.network)
            continue
        new_id = next(k for k in range(1, 65536) if k not in used)
        used.add(new_id)
        entries.append(DroneEntry(id=new_id, host=host, serial=serial, network=network_of(host, "ap")))
    return sorted(entries, key=lambda e: (e.serial is None, e.serial or "", e.id))


def _table(entry: DroneEntry) -> tomlkit.items.Table:
    table = tomlkit.table()
    table["id"] = entry.id
    if entry.host is not None:
        table["host"] = entry.host
    if entry.serial is not None:
        table["serial"] = entry.serial
    if entry.pad_cm is not None:
        table["pad_cm"] = [_number(v) for v in entry.pad_cm]
    if entry.network != "ap":
        table["network"] = entry.network
    if entry.airspace != "shared":
        table["airspace"] = entry.airspace
    for name in ("sdk_port", "command_port", "state_port", "video_port"):
        value = getattr(entry, name)
        if value is not None:
            table[name] = value
    return table


def _number(value: float) -> int | float:
    """A whole number of centimetres as an integer (``[40, 20]``, not ``[40.0, 20.0]``)."""
    return int(value) if float(value).is_integer() else float(value)


def write_fleet(path: Path, found: list[tuple[str, str]]) -> list[DroneEntry]:
    """Rewrite ``path``'s ``fleet.drones`` with the drones found; returns the new list.

    The file is edited with ``tomlkit``: everything but the drones keeps its text, comments and
    order; the drones become ``[[fleet.drones]]`` tables (an inline ``drones = [...]`` too). The
    result is loaded back before anything is written: a file that would not load is left as it
    was (``MissionError``).
    """
    mission = load_mission(path)
    document = tomlkit.parse(path.read_text(encoding="utf-8"))
    fleet = document.get("fleet")
    if fleet is None:
        fleet = tomlkit.table()
        document["fleet"] = fleet
    if "drones" in fleet:
        del fleet["drones"]
    entries = merged_fleet(mission, found)
    drones = tomlkit.aot()
    for entry in entries:
        drones.append(_table(entry))
    fleet.add(tomlkit.nl())
    fleet.add(tomlkit.comment("[[fleet.drones]] written by `swarmsense fleet scan --write`"))
    fleet.append("drones", drones)
    trial = path.with_name(f".{path.name}.scan")
    trial.write_text(tomlkit.dumps(document), encoding="utf-8")
    try:
        load_mission(trial)
    finally:
        loaded = trial.read_text(encoding="utf-8")
        trial.unlink()
    path.write_text(loaded, encoding="utf-8")
    return entries
