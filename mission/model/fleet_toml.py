"""``fleet scan --write MISSION``: the drones found put into a mission file's ``[[fleet.drones]]``.

Only those tables of the file change; its other lines, comments included, stay as they are.
The drones are listed in serial order. A serial the file knows keeps its id and everything
else its table says (pad, airspace, ports): only its host is updated. A table without a
serial whose host answered takes that drone's serial. A new serial gets the smallest id not
in use. A drone of the file that was not found stays (the check will say it is missing).
"""

from __future__ import annotations

import re
from pathlib import Path

from swarmsense.mission.model.mission_file import DroneEntry, Mission, MissionError, load_mission

_HEADER = re.compile(r"^\s*\[")
_DRONES = re.compile(r"^\s*\[\[\s*fleet\s*\.\s*drones\s*\]\]\s*(#.*)?$")


def merged_fleet(mission: Mission, found: list[tuple[str, str]]) -> list[DroneEntry]:
    """The file's drones and the ``(host, serial)`` found, as the new ``fleet.drones``."""
    entries = [e.model_copy() for e in mission.fleet.drones]
    by_serial = {e.serial: e for e in entries if e.serial is not None}
    by_host = {e.host: e for e in entries if e.serial is None}
    used = {e.id for e in entries}
    for host, serial in sorted(found, key=lambda pair: pair[1]):
        known = by_serial.get(serial)
        if known is None and host in by_host:
            known = by_host.pop(host)
            known.serial = serial
        if known is not None:
            known.host = host
            continue
        new_id = next(k for k in range(1, 65536) if k not in used)
        used.add(new_id)
        entries.append(DroneEntry(id=new_id, host=host, serial=serial))
    return sorted(entries, key=lambda e: (e.serial is None, e.serial or "", e.id))


def _table(entry: DroneEntry) -> str:
    lines = ["[[fleet.drones]]", f"id = {entry.id}", f'host = "{entry.host}"']
    if entry.serial is not None:
        lines.append(f'serial = "{entry.serial}"')
    if entry.pad_cm is not None:
        lines.append(f"pad_cm = [{entry.pad_cm[0]:g}, {entry.pad_cm[1]:g}]")
    if entry.airspace != "shared":
        lines.append(f'airspace = "{entry.airspace}"')
    for name in ("command_port", "state_port", "video_port"):
        value = getattr(entry, name)
        if value is not None:
            lines.append(f"{name} = {value}")
    return "\n".join(lines) + "\n"


def write_fleet(path: Path, found: list[tuple[str, str]]) -> list[DroneEntry]:
    """Rewrite ``path``'s ``[[fleet.drones]]`` tables with the drones found; returns the new list.

    The result is loaded back before anything is written: a file that would not load is left
    as it was (``MissionError``).
    """
    mission = load_mission(path)
    text = path.read_text(encoding="utf-8")
    if re.search(r"^\s*drones\s*=", text, flags=re.MULTILINE):
        raise MissionError(f"{path}: fleet.drones is written inline; use [[fleet.drones]] tables to let scan fill it")
    kept: list[str] = []
    inside = False
    for line in text.splitlines(keepends=True):
        if _DRONES.match(line):
            inside = True
            continue
        if inside and _HEADER.match(line):
            inside = False
        if not inside:
            kept.append(line)
    body = "".join(kept).rstrip("\n") + "\n"
    entries = merged_fleet(mission, found)
    new_text = body + "\n# [[fleet.drones]] written by `swarmsense fleet scan --write`\n"
    new_text += "\n".join(_table(e) for e in entries)
    trial = path.with_name(f".{path.name}.scan")
    trial.write_text(new_text, encoding="utf-8")
    try:
        load_mission(trial)
    finally:
        loaded = trial.read_text(encoding="utf-8")
        trial.unlink()
    path.write_text(loaded, encoding="utf-8")
    return entries
