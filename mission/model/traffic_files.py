"""Trajectory files: the ``[map] traffic = "file.csv"`` format, and SUMO's FCD output converted to it.

The format (one vehicle's positions over time, the shape pNEUMA and SUMO's floating car data both
reduce to): a header ``vehicle,t_s,x_cm,y_cm``, then one row per vehicle and instant. ``t_s`` is
drone seconds from the mission's first takeoff; ``x_cm``, ``y_cm`` are in the map frame (that of
``pad_cm``: cell 0's outer corner at the origin, x along the columns, y along the rows). A vehicle
moves straight between its rows, in time order, and is absent before its first row and after its
last. A vehicle's rows need not be together in the file; its instants must differ.

SUMO (``sumo --fcd-output fcd.xml``) writes ``<timestep time="..."><vehicle id x y .../>``, in
metres of the network's plane (x east, y north, as the map frame): ``fcd_rows`` scales them onto
the map, keeping the aspect (the network's bounding box fitted to the map, or ``cm_per_m`` given)
and counting time from the first timestep (``time_scale`` stretches it).
"""

from __future__ import annotations

import csv
import itertools
import math
import xml.etree.ElementTree as ElementTree
from collections.abc import Iterable, Iterator
from pathlib import Path

HEADER = ("vehicle", "t_s", "x_cm", "y_cm")

Row = tuple[str, float, float, float]


class TrajectoryError(ValueError):
    """A trajectory file that cannot be read: the message names the file, the line and the problem."""


def read_trajectories(path: Path) -> dict[str, list[tuple[float, float, float]]]:
    """Each vehicle's (t_s, x_cm, y_cm) rows in time order, by name, in the order first seen."""
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            return _tracks(path, csv.reader(handle))
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise TrajectoryError(f"{path}: not a UTF-8 text file") from None


def _tracks(path: Path, reader: Iterable[list[str]]) -> dict[str, list[tuple[float, float, float]]]:
    rows = iter(reader)
    header = [cell.strip() for cell in next(rows, [])]
    if tuple(header) != HEADER:
        got = ",".join(header) or "nothing"
        raise TrajectoryError(f"{path}: line 1: the header must be {','.join(HEADER)}, got {got}")
    tracks: dict[str, list[tuple[float, float, float]]] = {}
    for line, row in enumerate(rows, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        name, t_s, x_cm, y_cm = _row(path, line, row)
        tracks.setdefault(name, []).append((t_s, x_cm, y_cm))
    if not tracks:
        raise TrajectoryError(f"{path}: no vehicle rows after the header")
    for name, track in tracks.items():
        track.sort(key=lambda r: r[0])
        for a, b in itertools.pairwise(track):
            if a[0] == b[0]:
                raise TrajectoryError(f"{path}: vehicle {name!r} has two rows at t_s = {a[0]:g}")
    return tracks


def _row(path: Path, line: int, row: list[str]) -> Row:
    if len(row) != len(HEADER):
        raise TrajectoryError(f"{path}: line {line}: {len(row)} fields, expected {len(HEADER)} ({','.join(HEADER)})")
    name = row[0].strip()
    if not name:
        raise TrajectoryError(f"{path}: line {line}: vehicle: empty")
    values = []
    for column, text in zip(HEADER[1:], row[1:], strict=True):
        try:
            value = float(text)
        except ValueError:
            raise TrajectoryError(f"{path}: line {line}: {column}: {text.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise TrajectoryError(f"{path}: line {line}: {column}: must be finite, got {text.strip()}")
        values.append(value)
    return name, values[0], values[1], values[2]


def fcd_points(path: Path) -> Iterator[Row]:
    """SUMO FCD ``(vehicle, time, x, y)`` in the file's units (s, m), read as a stream."""
    try:
        time_s: float | None = None
        for event, element in ElementTree.iterparse(path, events=("start", "end")):
            if event == "start" and element.tag == "timestep":
                time_s = float(element.get("time", "nan"))
            elif event == "end" and element.tag == "vehicle":
                name, x, y = element.get("id"), element.get("x"), element.get("y")
                if time_s is None or name is None or x is None or y is None:
                    raise TrajectoryError(f"{path}: a <vehicle> without id, x, y or an enclosing <timestep time>")
                yield name, time_s, float(x), float(y)
                element.clear()
    except ElementTree.ParseError as exc:
        raise TrajectoryError(f"{path}: not SUMO FCD XML ({exc})") from None
    except (OSError, ValueError) as exc:
        raise TrajectoryError(f"{path}: {exc}") from None


def fcd_rows(
    path: Path, map_cm: tuple[float, float], cm_per_m: float | None = None, time_scale: float = 1.0
) -> list[Row]:
    """SUMO FCD as trajectory rows on a ``map_cm`` (width, height) map: the network's bounding box
    at the origin and fitted to the map (aspect kept) unless ``cm_per_m`` is given; time from the
    first timestep, times ``time_scale``."""
    points = list(fcd_points(path))
    if not points:
        raise TrajectoryError(f"{path}: no <vehicle> in any <timestep>")
    x0, y0 = min(p[2] for p in points), min(p[3] for p in points)
    width_m, height_m = max(p[2] for p in points) - x0, max(p[3] for p in points) - y0
    if cm_per_m is None:
        spans = [m / s for m, s in zip(map_cm, (width_m, height_m), strict=True) if s > 0]
        cm_per_m = min(spans) if spans else 1.0
    t0 = min(p[1] for p in points)
    return [(name, (t - t0) * time_scale, (x - x0) * cm_per_m, (y - y0) * cm_per_m) for name, t, x, y in points]


def write_trajectories(path: Path, rows: Iterable[Row]) -> int:
    """Write rows in the format; returns how many."""
    count = 0
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(HEADER)
        for name, t_s, x_cm, y_cm in rows:
            writer.writerow((name, f"{t_s:.3f}", f"{x_cm:.2f}", f"{y_cm:.2f}"))
            count += 1
    return count
