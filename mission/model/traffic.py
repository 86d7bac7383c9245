"""A living sensing map: the vehicles of ``[map] traffic``, and the requirements they make.

Two sources, one shape (``drivers.vehicles.Vehicles``):

* a **trajectory file** (``mission.model.traffic_files``: ``vehicle,t_s,x_cm,y_cm``);
* the **built-in model** (``traffic = "builtin"``), seeded (``traffic_seed``): vehicles drive
  the generated city's straight streets (``sensing_image.city_streets``), one lane each way
  (right-hand traffic, a quarter of the street's width off its middle), entering at one edge of
  the map and leaving at the other. Each street and direction has its own flow (a log-normal
  spread around ``FLOW_PER_S``) that swells and ebbs over a ``WAVE_S`` period, each with its own
  phase: densities that vary by street and over time. A lane's vehicles share its speed and keep
  ``HEADWAY_LENGTHS`` car lengths apart (no overtaking, no two in one place); where streets cross,
  vehicles pass through one another, as on a map that only shows them.

Scale: the generated street is 7 m wide (two lanes of 3.5 m), so a car (4.5 x 1.8 m, the
default ``vehicle_cm``) is 0.64 x 0.26 of it; it drives 10 m/s (36 km/h, a city street).

**Requirements from data** (``requirements = "traffic"``): the density of cell n is the
vehicle-seconds spent in it (vehicles sampled every ``SAMPLE_S``), over each slot's own drone
seconds (one slot: the whole traffic, at most ``HORIZON_S``); each slot's ``total_seconds``
are spread by the paper's equation 1, t(n) = f(n) / sum f x T.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarmsense.drivers.vehicles import Vehicles
from swarmsense.mission.model.streets import city_streets
from swarmsense.mission.model.traffic_files import read_trajectories

STREET_M = 7.0
"""The generated map's street, in metres: two lanes of 3.5 m."""
CAR_M = (4.5, 1.8)
SPEED_M_S = 10.0
FLOW_PER_S = 0.08
"""Vehicles per drone second entering a lane, before its spread and wave (a few in a cell's view)."""
FLOW_SPREAD = 0.6
"""The sd of the log of a lane's flow: some streets carry three times another's."""
WAVE_S = 600.0
WAVE_DEPTH = 0.7
"""The flow swings between 30 % and 170 % of the lane's own over a ``WAVE_S`` period."""
HEADWAY_LENGTHS = 2.0
HORIZON_S = 3600.0
"""The built-in traffic of a mission of one slot lasts this many drone seconds (slots: all of them)."""
SAMPLE_S = 1.0
MAX_SAMPLES = 3600
BRIGHT = (185, 250)
DARK = (5, 30)
BRIGHT_SHARE = 0.55
"""Roofs seen from above: white and silver cars are most of a city's, then black and dark ones."""

_CACHE: dict[tuple, Vehicles] = {}


@dataclass(frozen=True)
class TrafficSource:
    """What a mission's vehicles are made from (``Mission.traffic_source``): plain values, so that
    the mission file can ask for its requirements without this module knowing a mission."""

    traffic: str
    """"builtin", or a trajectory file's path (absolute, or relative to the working folder)."""
    seed: int
    width_cm: float
    height_cm: float
    vehicle_cm: tuple[float, float] | None
    horizon_s: float
    """How long the built-in traffic lasts (drone seconds from the first takeoff)."""


def vehicle_size(width_cm: float, height_cm: float, given: tuple[float, float] | None) -> tuple[float, float]:
    """The (length, width) of a vehicle on the map (cm): ``given``, or a car on the generated street."""
    if given is not None:
        return given
    street = city_streets(width_cm, height_cm).width_cm
    return street * CAR_M[0] / STREET_M, street * CAR_M[1] / STREET_M


def load_traffic(source: TrafficSource) -> Vehicles:
    """The vehicles, made once per source as it is on disk (raises ``TrajectoryError`` for a bad file)."""
    path = None if source.traffic == "builtin" else Path(source.traffic)
    key = (source, None if path is None else _stamp(path))
    if key not in _CACHE:
        if len(_CACHE) > 4:
            _CACHE.clear()
        size = vehicle_size(source.width_cm, source.height_cm, source.vehicle_cm)
        if path is None:
            _CACHE[key] = builtin_traffic(source, size)
        else:
            _CACHE[key] = from_tracks(read_trajectories(path), size, source.seed)
    return _CACHE[key]


def _stamp(path: Path) -> tuple[int, int] | None:
    try:
        stat = path.stat()
    except OSError:
        return None
    return stat.st_size, stat.st_mtime_ns


def from_tracks(
    tracks: dict[str, list[tuple[float, float, float]]], size_cm: tuple[float, float], seed: int
) -> Vehicles:
    """Vehicles from each one's time-ordered (t_s, x_cm, y_cm) rows; shades drawn from ``seed``."""
    segments: list[tuple[float, float, float, float, float, float, int, bool]] = []
    for index, track in enumerate(tracks.values()):
        if len(track) == 1:
            t, x, y = track[0]
            segments.append((t, t, x, y, x, y, index, True))
        for k, (a, b) in enumerate(itertools.pairwise(track)):
            segments.append((a[0], b[0], a[1], a[2], b[1], b[2], index, k == len(track) - 2))
    return _vehicles(segments, len(tracks), size_cm, seed, tuple(tracks))


def _vehicles(
    segments: list[tuple[float, float, float, float, float, float, int, bool]], count: int,
    size_cm: tuple[float, float], seed: int, names: tuple[str, ...],
) -> Vehicles:  # fmt: skip
    columns = list(zip(*segments, strict=True)) if segments else [()] * 8
    rng = np.random.default_rng([seed, 7])
    bright = rng.random(count) < BRIGHT_SHARE
    shade = np.where(bright, rng.integers(*BRIGHT, count), rng.integers(*DARK, count)).astype(np.uint8)
    t0, t1, x0, y0, x1, y1 = (np.asarray(c, dtype=np.float64) for c in columns[:6])
    vehicle, last = np.asarray(columns[6], dtype=np.int64), np.asarray(columns[7], dtype=bool)
    return Vehicles(t0, t1, x0, y0, x1, y1, vehicle, last, shade, size_cm, names)


def builtin_traffic(source: TrafficSource, size: tuple[float, float]) -> Vehicles:
    """The seeded street traffic over ``source.horizon_s`` (see the module's docstring)."""
    streets = city_streets(source.width_cm, source.height_cm)
    width, height = source.width_cm, source.height_cm
    speed = SPEED_M_S * streets.width_cm / STREET_M
    rng = np.random.default_rng(source.seed)
    lanes = [((x, -size[0]), (x, height + size[0])) for x in streets.xs_cm]
    lanes += [((-size[0], y), (width + size[0], y)) for y in streets.ys_cm]
    segments: list[tuple[float, float, float, float, float, float, int, bool]] = []
    for start, end in lanes:
        for direction in (1, -1):
            a, b = (start, end) if direction > 0 else (end, start)
            a, b = _keep_right(a, b, streets.width_cm / 4)
            transit = math.dist(a, b) / speed
            for t in _arrivals(rng, -transit, source.horizon_s, size[0] * HEADWAY_LENGTHS / speed):
                segments.append((t, t + transit, a[0], a[1], b[0], b[1], len(segments), True))
    return _vehicles(segments, len(segments), size, source.seed, ())


def _keep_right(
    a: tuple[float, float], b: tuple[float, float], offset: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The lane from ``a`` to ``b``: ``offset`` to the right of the street's middle."""
    length = math.dist(a, b)
    right = ((b[1] - a[1]) / length * offset, -(b[0] - a[0]) / length * offset)
    return (a[0] + right[0], a[1] + right[1]), (b[0] + right[0], b[1] + right[1])


def _arrivals(rng: np.random.Generator, begin: float, end: float, gap_s: float) -> list[float]:
    """A lane's entry instants: Poisson at a flow that waves over time (thinning), ``gap_s`` apart at least."""
    flow = FLOW_PER_S * math.exp(rng.normal(0.0, FLOW_SPREAD))
    phase = rng.uniform(0, 2 * math.pi)
    peak = flow * (1 + WAVE_DEPTH)
    times: list[float] = []
    t = begin
    while True:
        t += rng.exponential(1 / peak)
        if t >= end:
            return times
        wanted = flow * (1 + WAVE_DEPTH * math.sin(2 * math.pi * t / WAVE_S + phase))
        if rng.random() * peak < wanted and (not times or t - times[-1] >= gap_s):
            times.append(t)


def slot_windows(slots: int, slot_s: float | None, vehicles: Vehicles) -> list[tuple[float, float]]:
    """Each slot's traffic seconds: slot k's own, or (one slot) the traffic's whole span up to ``HORIZON_S``."""
    if slots > 1 and slot_s is not None:
        return [(k * slot_s, (k + 1) * slot_s) for k in range(slots)]
    first, last = vehicles.span_s()
    return [(max(0.0, first), min(max(last, SAMPLE_S), HORIZON_S))]


MapShape = tuple[int, int, float, float]
"""(rows, cols, width_cm, height_cm): the grid as the density needs it (``grid.Grid`` knows a
mission, which the mission file's own requirements cannot import)."""


def cell_vehicle_seconds(vehicles: Vehicles, shape: MapShape, window: tuple[float, float]) -> np.ndarray:
    """Vehicle-seconds spent in each cell during ``window``: the vehicles sampled every ``SAMPLE_S``,
    or at ``MAX_SAMPLES`` instants over a longer window (a day-long slot: every 24 s)."""
    rows, cols, width, height = shape
    seconds = np.zeros(rows * cols)
    step = max(SAMPLE_S, (window[1] - window[0]) / MAX_SAMPLES)
    for t in np.arange(window[0], window[1], step):
        xy, _, _ = vehicles.at(float(t))
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
        col = (xy[inside, 0] / width * cols).astype(int)
        row = (xy[inside, 1] / height * rows).astype(int)
        np.add.at(seconds, row * cols + col, step)
    return seconds


def traffic_requirements(
    vehicles: Vehicles, windows: list[tuple[float, float]], shape: MapShape, total_s: float
) -> list[list[float]]:
    """Each window's hover seconds per cell (equation 1 over ``total_s``); ``ValueError`` for a
    window no vehicle is on the map in."""
    key = (id(vehicles), tuple(windows), shape, total_s)
    cached = _REQUIREMENTS.get(key)
    if cached is not None and cached[0] is vehicles:
        return [list(row) for row in cached[1]]
    rows = []
    for slot, window in enumerate(windows):
        density = cell_vehicle_seconds(vehicles, shape, window)
        total = float(density.sum())
        if total <= 0:
            raise ValueError(
                f"no vehicle is on the map in slot {slot} ({window[0]:g}-{window[1]:g} s): nothing to derive its "
                "seconds from"
            )
        rows.append([round(float(f) / total * total_s, 3) for f in density])
    if len(_REQUIREMENTS) > 4:
        _REQUIREMENTS.clear()
    _REQUIREMENTS[key] = (vehicles, rows)
    return [list(row) for row in rows]


_REQUIREMENTS: dict[tuple, tuple[Vehicles, list[list[float]]]] = {}
