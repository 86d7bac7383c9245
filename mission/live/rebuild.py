"""A run folder put back together from a recording: ``swarmsense report RUN_DIR --recording FILE.mcap``.

In a deployment every agent writes its ``agent-<id>/`` folder on its own device; the cloud
recorder (``watch --record``, or ``launch``'s ``recording.mcap``) holds what came over the
mesh, which includes each agent's folder (``drone/<id>/records``, ``swarm.records_feed``) and
each sensed cell's picture (``drone/<id>/frame``). From those this writes the folders of the
agents whose records are not in ``RUN_DIR`` already (records found there are the source of
truth and are kept), the frames that are missing (the JPEG sent over the mesh, saved as the PNG
the visit names: the same picture, JPEG-compressed once), and, if it is not there,
``results.json``, assembled as ``launch`` would. ``report`` then draws from the folder as usual.

Each batch says where its text goes in ``records.jsonl``; pieces that repeat (the agent's last
sweep sends its whole folder again) are joined once. A piece lost on the way and not sent again
(an agent killed before its sweep) leaves a hole: the rebuild says which bytes are missing and
goes on with the lines around it. Each drone's published selection (``drone/<id>/plan``) becomes
its ``selection.json`` where the batches brought none of that round; an EPOS round whose missing
iterations neither the root's global responses nor those selections fill (``results.round_holes``)
fails as ``IncompleteRun``.
"""

from __future__ import annotations

import io
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from PIL import Image

from swarmsense.mission.live.mcap_recording import recorded_messages
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.results.assemble import Overrides, assemble
from swarmsense.mission.results.records import agent_dir, read_records

_TOPIC = re.compile(r"^swarmsense/([A-Za-z0-9_\-]+)/drone/(\d+)/(records|frame|plan)$")


class RebuildError(ValueError):
    """The recording cannot give this run folder (not MCAP, another mission's, no agents' records)."""


@dataclass
class Rebuilt:
    """What the rebuild wrote, and what it could not."""

    agents: list[int] = field(default_factory=list)
    """Drones whose folder came from the recording."""
    kept: list[int] = field(default_factory=list)
    """Drones whose records were in the run folder already (left as they were)."""
    missing: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    """Per drone, the byte ranges of ``records.jsonl`` the recording lacks (lost, and no sweep came)."""
    frames: int = 0
    results: bool = False
    """Whether ``results.json`` was assembled here."""
    unreadable: int = 0
    """``records`` messages that were no batch (counted, left out)."""

    def lines(self) -> list[str]:
        """What to tell the user, one line each."""
        out = []
        if self.agents:
            out.append(f"agents' folders from the recording: {', '.join(map(str, self.agents))}")
        if self.kept:
            out.append(f"agents' records already in the folder (kept): {', '.join(map(str, self.kept))}")
        for drone, holes in sorted(self.missing.items()):
            lost = ", ".join(f"{a}-{b}" for a, b in holes)
            out.append(f"drone {drone}: bytes {lost} of its records.jsonl are not in the recording (lines lost)")
        if self.unreadable:
            out.append(f"{self.unreadable} records messages were no batch (left out)")
        out.append(f"frames written: {self.frames}")
        return out


def _batch(message: dict[str, Any]) -> tuple[int, int, str, dict[str, str]] | None:
    """(seq, at, text, files) of a recorded ``records`` batch; None if it is none."""
    body = message.get("body")
    if not isinstance(body, dict):
        return None
    seq, at, text, files = body.get("seq"), body.get("at"), body.get("text"), body.get("files")
    if not isinstance(seq, int) or not isinstance(at, int) or at < 0 or not isinstance(text, str):
        return None
    if not isinstance(files, dict) or not all(isinstance(x, str) for x in files.values()):
        return None
    return seq, at, text, files


def _join(chunks: list[tuple[int, str]]) -> tuple[str, list[tuple[int, int]]]:
    """The file's text from (offset, text) pieces, and its holes as (from, to) byte ranges.

    Pieces may repeat or overlap (the agent's last sweep sends everything again); what the
    holes held is lost, and the text goes on after them (pieces begin at a line's start).
    """
    text: list[str] = []
    length = 0
    holes: list[tuple[int, int]] = []
    for at, piece in sorted(chunks):
        if at > length:
            holes.append((length, at))
            text.append("" if not text or text[-1].endswith("\n") else "\n")  # (a cut line ends here)
            length = at
        if at + len(piece) > length:
            text.append(piece[length - at :])
            length = at + len(piece)
    return "".join(text), holes


def rebuild_run(recording: Path, out: Path, mission: Mission) -> Rebuilt:
    """Write ``out``'s missing agents' folders, frames and ``results.json`` from ``recording``."""
    done = write_agent_folders(recording, out, mission)
    if not (out / "results.json").is_file():
        drones = done.agents + done.kept
        records = {d: read_records(agent_dir(out / "agents", d) / "records.jsonl") for d in drones}
        planned = [r for recs in records.values() for r in recs if r["event"] == "planned"]
        opened = [r for recs in records.values() for r in recs if r["event"] == "mesh-open"]
        processes = len({r.get("zid") for r in opened}) or None
        layout = {
            "processes": processes,
            "agents_per_process": round(len(drones) / processes) if processes else None,
            "mode": next((r.get("mode") for r in opened), None),
            "from_recording": recording.name,
        }
        beta = next((r["beta"] for r in planned if "beta" in r), None)
        seed = next((r["seed"] for r in planned if "seed" in r), None)
        flying = any(r["event"] == "flight" for recs in records.values() for r in recs)
        # (the EPOS time from the agents' own clocks, as for a re-planned round)
        assemble(mission, out, float("nan"), layout, Overrides(beta, seed), flying)
        done.results = True
    return done


def write_agent_folders(recording: Path, out: Path, mission: Mission) -> Rebuilt:
    """The agents' folders and frames of ``recording`` that ``out`` lacks (no ``results.json``)."""
    if recording.suffix != ".mcap":
        raise RebuildError(f"{recording}: a report is rebuilt from an MCAP recording (FILE.mcap)")
    if not recording.is_file():
        raise RebuildError(f"{recording}: no such file")
    batches: dict[int, list[tuple[int, int, str, dict[str, str]]]] = {}
    frames: list[tuple[int, int, int, bytes]] = []
    published: dict[int, dict[str, Any]] = {}
    done = Rebuilt()
    missions: set[str] = set()
    for topic, _, _, message in recorded_messages(recording):
        found = _TOPIC.match(topic)
        if found is None:
            continue
        missions.add(found.group(1))
        if found.group(1) != mission.mission.id:
            continue
        drone = int(found.group(2))
        if found.group(3) == "plan":
            _newest_selection(published, drone, message.get("body"))
            continue
        if found.group(3) == "frame":
            body = message["body"]
            if isinstance(body.get("cell"), int):
                frames.append((drone, int(message.get("run", 0)), body["cell"], body["jpeg"]))
            continue
        batch = _batch(message)
        if batch is None:
            done.unreadable += 1
            continue
        batches.setdefault(drone, []).append(batch)
    if not batches:
        also = f" (it holds mission {', '.join(sorted(missions))})" if missions - {mission.mission.id} else ""
        raise RebuildError(f"{recording}: no agents' records of mission {mission.mission.id!r}{also}")
    agents_out = out / "agents"
    for drone in sorted(batches):
        folder = agent_dir(agents_out, drone)
        if (folder / "records.jsonl").is_file():
            done.kept.append(drone)
            continue
        holes = _write_folder(folder, batches[drone])
        _write_selection(folder, published.get(drone))
        done.agents.append(drone)
        if holes:
            done.missing[drone] = holes
    done.frames = _write_frames(out, frames)
    return done


def _write_folder(folder: Path, batches: list[tuple[int, int, str, dict[str, str]]]) -> list[tuple[int, int]]:
    """``records.jsonl`` and the newest version of each file; returns the records' holes."""
    folder.mkdir(parents=True, exist_ok=True)
    text, holes = _join([(at, piece) for _, at, piece, _ in batches])
    (folder / "records.jsonl").write_text(text, encoding="utf-8")
    newest: dict[str, str] = {}
    for _, _, _, files in sorted(batches, key=lambda b: b[0]):
        newest.update(files)
    for name, body in newest.items():
        if "/" not in name and "\\" not in name and not name.startswith("."):  # (a file name, nothing else)
            (folder / name).write_text(body, encoding="utf-8")
    return holes


def _newest_selection(published: dict[int, dict[str, Any]], drone: int, body: Any) -> None:
    """Keep the selection of the latest round a drone published (``drone/<id>/plan``)."""
    newer = isinstance(body, dict) and isinstance(body.get("run"), int)
    if newer and (drone not in published or body["run"] >= published[drone]["run"]):
        published[drone] = body


def _write_selection(folder: Path, selection: dict[str, Any] | None) -> None:
    """The published selection as the agent wrote it (``selection.json``), where its folder's batches
    hold none of that round: an agent frozen right after its round published it, and no batch more."""
    path = folder / "selection.json"
    if selection is None:
        return
    try:
        had = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        had = None
    if not isinstance(had, dict) or not isinstance(had.get("run"), int) or had["run"] < selection["run"]:
        path.write_text(json.dumps(selection, indent=2) + "\n", encoding="utf-8")


def _write_frames(out: Path, frames: list[tuple[int, int, int, bytes]]) -> int:
    """Each cell's picture at the path its visit names (``frames/drone-<id>/run<r>-cell<c>.png``), if missing."""
    written = 0
    for drone, run, cell, jpeg in frames:
        path = out / "frames" / f"drone-{drone}" / f"run{run}-cell{cell}.png"
        if path.is_file():
            continue
        try:
            picture = Image.open(io.BytesIO(jpeg))
            picture.load()
        except OSError:
            continue  # not a picture: the cell shows as missing in the mosaic
        path.parent.mkdir(parents=True, exist_ok=True)
        picture.save(path)
        written += 1
    return written
