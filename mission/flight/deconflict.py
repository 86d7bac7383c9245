"""Parallel trips that never meet: one schedule every agent computes alike, and the waits it implies.

The rule, in full (the same in every agent, no coordinator):

1. A trip is a list of **spans**. A span is the straight segment a drone flies *and the point it
   then stays at*, from the moment it leaves the segment's start until it leaves the segment's
   end: the takeoff span is the pad itself; each leg is cut in pieces of at most ``PIECE_CM``,
   a span each, the last one's stay the cell's hover; the last leg, home, ends with the
   landing. While a span lasts, the drone is somewhere on its segment, so two drones whose
   current spans are farther apart than the clearance (the separation plus a margin) cannot
   conflict.
2. Every member publishes its spans at the start of a round. From all of them, every agent
   computes the same **nominal schedule** (``schedule``): in the trip order, each trip gets the
   earliest start (a takeoff delay, or a wait where a held drone hovers) at which none of its
   spans overlaps in time (with ``gap_s`` to spare) a span of an earlier trip that comes within
   the clearance. Nothing here waits in mid-air between two cells in the plan; that only happens
   when the real flight runs late or early.
3. The schedule orders every pair of spans that come within the clearance. In flight a drone
   starts a span only once every span ordered before it has **ended** (``Schedule.after``), as
   the other drones' published progress says. Progress only grows, so a lost or late message
   only makes a drone wait longer, never go too soon; the order comes from a schedule in which
   each such pair is apart in time, so the waits form no cycle (no deadlock), however late
   anybody runs.

A drone that may still hover where nobody knows (a failure, a vanished agent) keeps its current
and next spans until it is known down (``FROZEN_S``); that is the board's part, not this module's.
"""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarmsense.drivers.base import AUTOLAND_S, LONGEST_SILENCE_S, MIN_GO_CM

Point = tuple[float, float]

TAKEOFF_S = 6.0
"""Nominal drone seconds from the takeoff command to leaving the pad: takeoff, descent, checks."""
CELL_OVERHEAD_S = 1.5
"""Nominal drone seconds a cell costs beyond its leg and hover: the battery readings, the frame."""
LOCALISE_S = 3.5
"""Nominal drone seconds more a cell costs when the drone localises (``execution.localise``): the
settle and the video's latency before the frame it registers (1.3 s), and a correction's bump
(about 1.4 s up and across at 20 cm/s, 0.5 s down, the replies)."""
FIX_CM = 1.0
"""What a fix leaves of a drone's position uncertainty: the registration's error (well under a
millimetre against the emulator's picture) and the correction's own error (5 % of a few cm)."""
LAND_S = 5.0
"""Nominal drone seconds from reaching the pad to landed (the ``land`` and its reading)."""
PARK_CLIMB_CM = 85
"""How far a held drone climbs out of the others' way: above ``separation_vertical_cm`` (60) of
the drones at the sensing height, even of one 21 cm up in a correction's bump
(``localise.BUMP_CM``), with 4 cm to spare."""
PARK_CLIMB_S = PARK_CLIMB_CM / 40.0 + 1.0
"""Nominal drone seconds of that climb (or the descent): at 40 cm/s, and the reply."""
PIECE_CM = 40.0
"""The longest piece of a leg with a span of its own: a drone claims a long leg piece by piece
(and may wait between two pieces, hovering), so a drone it passes waits for one piece of it, not
for the whole line. On the paper's mission, ten at once, the nominal mission time is 43 % of the
sequential one with whole legs, 35.1 % with pieces of at most 50 cm, 34.9 % with 40 cm (shorter
pieces change little: a piece must exceed 20 cm on an axis to be a ``go`` at all)."""
FROZEN_S = AUTOLAND_S + LONGEST_SILENCE_S + 5.0
"""Drone seconds after a drone's failure (or its agent's departure) until it is known down: a
Tello lands by itself 15 s after the last command it heard, counted from the end of a motion of
at most ``LONGEST_SILENCE_S``; 5 s more for the landing itself."""


@dataclass(frozen=True)
class Span:
    """A leg from ``a`` to ``b`` in a straight line (map frame, cm), ``travel_s``, then ``hover_s`` at ``b``.

    It has two **parts** that other drones must keep clear of: the leg (the segment, while it is
    flown) and the stay (the point ``b``, from the leg's start until the drone leaves ``b``: the
    drone cannot stop short of ``b`` once the leg began, so ``b`` is held from then on).
    """

    a: Point
    b: Point
    travel_s: float
    hover_s: float
    up: bool = False
    """The stay is up in the parking layer (a held drone climbed out of the others' way); the
    leg, a climb or a descent at one point, passes through the sensing height. Only made by
    ``schedule``, never sent."""
    slack_cm: float = 0.0
    """How far the drone may really be from this span while it lasts (its position uncertainty,
    ``Drift``): the clearance to any other drone's part grows by both parts' slack."""

    @property
    def duration_s(self) -> float:
        return self.travel_s + self.hover_s

    def to_wire(self) -> list[float]:
        return [self.a[0], self.a[1], self.b[0], self.b[1], self.travel_s, self.hover_s, 1.0 if self.up else 0.0,
                self.slack_cm]  # fmt: skip

    @classmethod
    def from_wire(cls, values: list[float]) -> Span:
        if len(values) != 8:
            raise ValueError("a span is eight numbers")
        ax, ay, bx, by, travel, hover, up, slack = (float(v) for v in values)
        if not all(math.isfinite(v) for v in (ax, ay, bx, by, travel, hover, slack)) or min(travel, hover, slack) < 0:
            raise ValueError("a span needs finite numbers, its times and slack >= 0")
        return cls((ax, ay), (bx, by), travel, hover, up == 1.0, slack)


def _point_segment2(px, py, ax, ay, bx, by):
    """The squared distance from point p to segment ab, for floats and numpy arrays alike.

    One expression for both, operation for operation: the vectorised pass of ``_Near.prime``
    and the scalar ``near`` then agree to the last bit (IEEE arithmetic, no square root), so a
    pair at the clearance's edge is near or not the same way in every agent.
    """
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    if isinstance(length2, np.ndarray):
        flat = length2 == 0
        t = np.clip(((px - ax) * dx + (py - ay) * dy) / np.where(flat, 1.0, length2), 0.0, 1.0)
        t = np.where(flat, 0.0, t)
    else:
        t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
    ex, ey = px - ax - t * dx, py - ay - t * dy
    return ex * ex + ey * ey


def _cross(px, py, qx, qy, rx, ry):
    return (qx - px) * (ry - py) - (qy - py) * (rx - px)


def _segments_near(ab: tuple[Any, Any, Any, Any], cd: tuple[Any, Any, Any, Any], clearance_cm: Any) -> Any:
    """Whether segments ab and cd come closer than the clearance (crossing counts), floats or arrays.

    Each segment is ``(x0, y0, x1, y1)``, every coordinate a float or an array (the numpy table's
    blocks pass columns, and the answer is then an array); so may the clearance be (one per pair).
    """
    ax, ay, bx, by = ab
    cx, cy, dx, dy = cd
    crossing = (_cross(ax, ay, bx, by, cx, cy) * _cross(ax, ay, bx, by, dx, dy) < 0) & (
        _cross(cx, cy, dx, dy, ax, ay) * _cross(cx, cy, dx, dy, bx, by) < 0
    )
    nearest2 = _point_segment2(ax, ay, cx, cy, dx, dy)
    for d2 in (_point_segment2(bx, by, cx, cy, dx, dy), _point_segment2(cx, cy, ax, ay, bx, by),
               _point_segment2(dx, dy, ax, ay, bx, by)):  # fmt: skip
        nearest2 = np.minimum(nearest2, d2) if isinstance(nearest2, np.ndarray) else min(nearest2, d2)
    return crossing | (nearest2 < clearance_cm * clearance_cm)


def segment_distance(a: Point, b: Point, c: Point, d: Point) -> float:
    """The least distance between segment ab and segment cd (0 where they cross)."""
    if _cross(*a, *b, *c) * _cross(*a, *b, *d) < 0 and _cross(*c, *d, *a) * _cross(*c, *d, *b) < 0:
        return 0.0
    squares = (_point_segment2(*a, *c, *d), _point_segment2(*b, *c, *d), _point_segment2(*c, *a, *b),
               _point_segment2(*d, *a, *b))  # fmt: skip
    return math.sqrt(min(squares))


@dataclass(frozen=True)
class Part:
    """What a drone holds while a span lasts: its leg (a segment) or its stay (a point), with when."""

    drone: int
    index: int
    """``2k`` the leg of span ``k``, ``2k + 1`` its stay: the part has ended once the drone's progress exceeds it."""
    a: Point
    b: Point
    start_s: float
    end_s: float
    up: bool = False
    """In the parking layer: clear of every part at the sensing height."""
    shape: int = -1
    """``shape_of(a, b, up, slack_cm)``: what ``_Near`` looks pairs up by (a number hashes faster than points)."""
    slack_cm: float = 0.0
    """Its span's position uncertainty (``Span.slack_cm``)."""


_SHAPES: dict[tuple[Point, Point, bool, float], int] = {}


def shape_of(a: Point, b: Point, up: bool, slack_cm: float = 0.0) -> int:
    """A number for a part's geometry (and slack), the same for the same one for as long as the process runs.

    (The table grows by the new geometries of each round: a few hundred numbers a round.)
    """
    key = (a, b, up, slack_cm)
    found = _SHAPES.get(key)
    if found is None:
        found = _SHAPES.setdefault(key, len(_SHAPES))
    return found


def near(a: Point, b: Point, c: Point, d: Point, clearance_cm: float) -> bool:
    """Whether segments ab and cd come closer than ``clearance_cm`` (a point is a segment of no length)."""
    return bool(_segments_near((a[0], a[1], b[0], b[1]), (c[0], c[1], d[0], d[1]), clearance_cm))


def _shapes(trips: dict[int, Trip]) -> set[tuple[Point, Point, bool, float]]:
    """Every part geometry the trips can have (also up in the parking layer)."""
    return {
        shape
        for t in trips.values()
        for s in t.spans
        for up in (False, True)
        for shape in ((s.a, s.b, up, s.slack_cm), (s.b, s.b, up, s.slack_cm))
    }


DENSE_MAX = 3000
"""Geometries up to which ``_Near`` works out every pair at once, as a table (9 MB; the paper's ten
trips have ~600). A hundred drones with ten in the air have ~10,000: a 100 MB table per agent
process that took 10 s to fill (and, worked out at once, gigabytes of intermediates, which the
host's memory could not hold). Beyond it, each question is worked out when asked, for the parts
asked about only: the same expression, element for element, so the same answers."""
ROWS_PER_BLOCK = 256
"""Rows of the table worked out at once (the float intermediates are ~64 bytes per cell)."""


@dataclass(frozen=True)
class _Geometry:
    """Some parts' geometries as arrays, for asking ``_Near`` about many at once."""

    ends: np.ndarray | None
    """(n, 4): each part's ``a`` and ``b`` (None when ``_Near`` keeps a table: it needs only the rows)."""
    up: np.ndarray | None
    index: np.ndarray | None
    """Their rows in the table (None when ``_Near`` keeps none)."""


class _Near:
    """``near`` for the pairs of part geometries a schedule asks about (numpy).

    A schedule asks about the same pairs at every delay and trip order: ~50,000 pairs for the
    paper's ten trips, each many times. Up to ``DENSE_MAX`` geometries the table holds them all
    as a boolean matrix over the geometries (``Part.shape``), grown by a row and a column for one
    not seen before; beyond, ``hits`` works out just the pairs it is asked about.
    """

    def __init__(self, clearance_cm: float, dense_max: int = DENSE_MAX) -> None:
        self.clearance_cm = clearance_cm
        self.dense_max = dense_max
        self.dense = True
        self._index: dict[int, int] = {}
        self._ends = np.zeros((0, 5))
        self._up = np.zeros(0, dtype=bool)
        self.matrix = np.zeros((0, 0), dtype=bool)

    def prime(self, trips: dict[int, Trip]) -> None:
        """Add the geometries of every part the trips can have (also up in the parking layer) at once."""
        shapes = sorted(_shapes(trips))
        if len(shapes) + len(self._index) > self.dense_max:
            self.dense = False  # too many for a table: ``hits`` answers each question as it comes
            return
        self._add([(shape_of(a, b, up, slack), a, b, up, slack) for a, b, up, slack in shapes])

    def _add(self, new: list[tuple[int, Point, Point, bool, float]]) -> None:
        new = [n for n in new if n[0] not in self._index]
        if not new:
            return
        first = len(self._index)
        for k, (shape, *_) in enumerate(new):
            self._index[shape] = first + k
        ends = np.vstack([self._ends, np.array([[a[0], a[1], b[0], b[1], slack] for _, a, b, _, slack in new])])
        up = np.concatenate([self._up, np.array([n[3] for n in new], dtype=bool)])
        block = np.empty((len(new), len(ends)), dtype=bool)
        for lo in range(0, len(new), ROWS_PER_BLOCK):  # the new ones against all (the old block is known),
            block[lo : lo + ROWS_PER_BLOCK] = self._block(  # a few rows at a time: bounded memory
                ends[first + lo : first + lo + ROWS_PER_BLOCK], up[first + lo : first + lo + ROWS_PER_BLOCK], ends, up
            )
        matrix = np.zeros((len(ends), len(ends)), dtype=bool)
        matrix[:first, :first] = self.matrix
        matrix[first:, :] = block
        matrix[:, first:] = block.T  # (near is symmetric)
        self._ends, self._up, self.matrix = ends, up, matrix

    def _block(self, rows: np.ndarray, rows_up: np.ndarray, cols: np.ndarray, cols_up: np.ndarray) -> np.ndarray:
        """(len(rows), len(cols)): which row geometry comes near which column geometry.

        Rows are ``(x0, y0, x1, y1, slack)``: a pair is near within the clearance plus both slacks.
        Only pairs whose bounding boxes come within that (and 1 cm, for the rounding) can be near:
        the exact expression is worked out for those alone (on a map of a hundred trips, a few in
        a hundred), element for element as for all of them.
        """
        reach = self.clearance_cm + 1.0 + rows[:, None, 4] + cols[None, :, 4]
        box_r = np.minimum(rows[:, :2], rows[:, 2:4]), np.maximum(rows[:, :2], rows[:, 2:4])
        box_c = np.minimum(cols[:, :2], cols[:, 2:4]), np.maximum(cols[:, :2], cols[:, 2:4])
        candidate = rows_up[:, None] == cols_up[None, :]
        for axis in (0, 1):
            candidate &= box_r[0][:, None, axis] - reach <= box_c[1][None, :, axis]
            candidate &= box_c[0][None, :, axis] - reach <= box_r[1][:, None, axis]
        i, j = np.nonzero(candidate)
        block = np.zeros(candidate.shape, dtype=bool)
        if len(i):
            r, c = [rows[i, k] for k in range(4)], [cols[j, k] for k in range(4)]
            clearance = self.clearance_cm + rows[i, 4] + cols[j, 4]
            block[i, j] = _segments_near((r[0], r[1], r[2], r[3]), (c[0], c[1], c[2], c[3]), clearance)
        return block

    def local(self, part: Part) -> int:
        """The row of ``part``'s geometry."""
        found = self._index.get(part.shape)
        if found is None:
            self._add([(part.shape, part.a, part.b, part.up, part.slack_cm)])
            found = self._index[part.shape]
        return found

    def geometry(self, items: list[Part]) -> _Geometry:
        """What ``hits`` needs of ``items``: their rows in the table, or (without one) their ends."""
        if self.dense:
            return _Geometry(None, None, np.array([self.local(p) for p in items], dtype=int))
        ends = np.array([[p.a[0], p.a[1], p.b[0], p.b[1], p.slack_cm] for p in items], dtype=float).reshape(-1, 5)
        return _Geometry(ends, np.array([p.up for p in items], dtype=bool), None)

    @staticmethod
    def subset(geometry: _Geometry, picked: np.ndarray) -> _Geometry:
        """The geometry of some of the parts of ``geometry`` (``picked``: their positions in it)."""
        return _Geometry(*(None if a is None else a[picked] for a in (geometry.ends, geometry.up, geometry.index)))

    def hits(self, mine: list[Part], theirs: _Geometry) -> np.ndarray:
        """(len(mine), len(theirs)): which of ``theirs`` each of ``mine`` comes near."""
        if self.dense:
            rows = np.array([self.local(p) for p in mine], dtype=int)
            assert theirs.index is not None
            return self.matrix[rows][:, theirs.index]  # (after ``local``: the table may have grown)
        mine_geometry = self.geometry(mine)
        assert mine_geometry.ends is not None and mine_geometry.up is not None
        assert theirs.ends is not None and theirs.up is not None
        return self._block(mine_geometry.ends, mine_geometry.up, theirs.ends, theirs.up)

    def parts(self, p: Part, q: Part) -> bool:
        if self.dense:
            return bool(self.matrix[self.local(p), self.local(q)])
        return p.up == q.up and near(p.a, p.b, q.a, q.b, self.clearance_cm + p.slack_cm + q.slack_cm)

    def __call__(self, a: Point, b: Point, c: Point, d: Point, slack_cm: float = 0.0) -> bool:
        return near(a, b, c, d, self.clearance_cm + slack_cm)


def leg_points(a: Point, b: Point, piece_cm: float | None = PIECE_CM) -> list[Point]:
    """The ends of the pieces of the leg from ``a`` to ``b`` (``b`` last): equal pieces of at most
    ``piece_cm`` (None: the leg whole), each long enough for a ``go`` on one axis at least.

    The executor flies exactly these points, and ``trip_spans`` claims exactly these pieces: the
    two must agree, so both ask this function.
    """
    if piece_cm is None:
        return [b]
    dx, dy = b[0] - a[0], b[1] - a[1]
    pieces = math.ceil(math.hypot(dx, dy) / piece_cm)
    # A Tello flies no ``go`` of 20 cm or less on every axis: every piece must exceed it (2 cm to
    # spare for the rounding to whole cm), or it would be skipped and the drone not be where claimed.
    pieces = max(1, min(pieces, int(max(abs(dx), abs(dy)) // (MIN_GO_CM + 2))))
    return [(a[0] + dx * k / pieces, a[1] + dy * k / pieces) for k in range(1, pieces)] + [b]


@dataclass(frozen=True)
class Drift:
    """How a drone's position uncertainty grows between fixes: the ``slack_cm`` of its spans.

    Bounds, added up (not root-summed: a drift that keeps its direction over a hover adds up):
    each leg may end ``move_share`` of its length off, each second of hovering may wander
    ``hover_cm_s``. A drone that ``fixes`` its position at every cell (it localises and has
    video) starts each cell's hover ``FIX_CM`` off; one that does not, carries it all.
    """

    move_share: float
    hover_cm_s: float
    fixes: bool
    start_cm: float = 0.0
    """The uncertainty where the trip starts (a held drone's: what it gathered since its last fix)."""
    fix_at: frozenset[Point] | None = None
    """Where it ``fixes``: at these cells only (those with a mission pad in sight), or at every one (None)."""
    fix_cm: float = FIX_CM
    """How far from its point a fixed drone may be: ``FIX_CM`` and the tolerance within which it is
    not corrected."""


NO_DRIFT = Drift(0.0, 0.0, False)


@dataclass(frozen=True)
class TripRoute:
    """Where a trip goes: from ``start`` (a held drone's spot; None: on the ground at ``pad``) through
    ``points`` (hovering ``hovers`` drone seconds at each) back to ``pad``, or on to ``land`` (a
    charging station a sortie lands on). ``up``: the held drone still hovers in the parking layer."""

    pad: Point
    points: list[Point] = field(default_factory=list)
    hovers: list[float] = field(default_factory=list)
    start: Point | None = None
    up: bool = False
    land: Point | None = None

    @property
    def airborne(self) -> bool:
        return self.start is not None


def trip_spans(
    route: TripRoute, speed_cm_s: float, piece_cm: float | None = PIECE_CM, overhead_s: float = CELL_OVERHEAD_S,
    drift: Drift = NO_DRIFT,
) -> list[Span]:  # fmt: skip
    """The spans of a trip along ``route`` at ``speed_cm_s``, its legs cut every ``piece_cm``, each
    cell costing ``overhead_s`` beyond its hover, each span's slack grown by ``drift``.

    A drone on the ground starts with the takeoff span at its pad (no leg, the takeoff as its
    travel); one in the air (held for a new plan) with a span of no length where it hovers. Each
    leg is cut in pieces (``leg_points``), one span each: a piece short of the cell stays for no
    time (the drone flies on, unless it must wait there). The last piece of the last leg ends at
    the pad (or ``land``), the landing its stay. A trip without points (a plan to stay on the ground) has no
    spans; a held drone with none flies home. A held drone still ``up`` in the parking layer (a
    hold came while it waited there) hovers up there first, out of everybody's way, and its
    second span is its descent.
    """
    start, pad = route.start, route.pad
    slack = _half_up(drift.start_cm)
    if start is None:
        if not route.points:
            return []
        slack += drift.hover_cm_s * TAKEOFF_S
        spans = [Span(pad, pad, TAKEOFF_S, 0.0, slack_cm=_half_up(slack))]
    elif route.up:
        spans = [Span(start, start, 0.0, 0.0, up=True, slack_cm=slack), Span(start, start, PARK_CLIMB_S, 0.0,
                 slack_cm=slack)]  # fmt: skip
    else:
        spans = [Span(start, start, 0.0, 0.0, slack_cm=slack)]
    here = pad if start is None else start
    cells = [(p, h + overhead_s, True) for p, h in zip(route.points, route.hovers, strict=True)]
    for point, stay, cell in [*cells, (route.land or pad, LAND_S, False)]:
        ends = leg_points(here, point, piece_cm)
        for k, end in enumerate(ends):
            last = k == len(ends) - 1
            slack += drift.move_share * math.dist(here, end)
            widest = slack
            if last:  # the stay: a fix on arrival starts it FIX_CM off; without one the leg's error stays
                fixed = cell and drift.fixes and (drift.fix_at is None or point in drift.fix_at)
                after = (drift.fix_cm if fixed else slack) + drift.hover_cm_s * stay
                widest, slack = max(slack, after), after
            spans.append(Span(here, end, math.dist(here, end) / speed_cm_s, stay if last else 0.0,
                              slack_cm=_half_up(widest)))  # fmt: skip
            here = end
    return spans


def _half_up(cm: float) -> float:
    """A slack rounded up to the half centimetre: spans of one geometry share a row of ``_Near``'s table."""
    return math.ceil(cm * 2.0) / 2.0


@dataclass
class Trip:
    """One member's part of the round: its spans, and whether it starts in the air (held)."""

    spans: list[Span]
    airborne: bool = False

    @property
    def stretch(self) -> int | None:
        """The span whose stay stretches by the trip's delay: a held trip waits where it hovers
        (span 0), a parked one up in the parking layer (span 1); a ground trip is shifted whole."""
        if not self.airborne:
            return None
        return 1 if len(self.spans) > 1 and self.spans[1].up else 0


@dataclass
class Schedule:
    """The nominal schedule of a round and the waits it implies.

    ``starts[d][k]`` is when drone ``d`` nominally starts span ``k`` (drone seconds from the
    round's start); ``after[d][k]`` lists the parts ``(other, j)`` that must have ended (the
    other's progress > j) before ``d`` starts span ``k``. ``landed_in_place`` names held drones
    whose trip became a landing where they are: the last resort of parking, not expected.
    """

    starts: dict[int, list[float]] = field(default_factory=dict)
    ends: dict[int, list[float]] = field(default_factory=dict)
    """``ends[d][j]``: when part ``j`` of drone ``d`` nominally ends."""
    after: dict[int, list[list[tuple[int, int]]]] = field(default_factory=dict)
    trips: dict[int, Trip] = field(default_factory=dict)
    landed_in_place: list[int] = field(default_factory=list)
    parked: list[int] = field(default_factory=list)
    """Held drones in each other's way (each one's route passes where another hovers): the first
    climbs ``PARK_CLIMB_CM`` into the parking layer at once, waits there, and comes down to fly
    its route when the schedule says (its trip gains a climb span and a descent span after the first)."""
    _due_before_takeoff: dict[int, list[tuple[int, int]]] = field(default_factory=dict, repr=False, compare=False)
    """Per drone, the parts ``before_takeoff`` looks at (asked each time the drone's board changes)."""

    @property
    def end_s(self) -> float:
        """When the last trip nominally lands."""
        return max((ends[-1] for ends in self.ends.values() if ends), default=0.0)

    def before_takeoff(self, drone: int, ended) -> list[int]:
        """The drones whose parts near ``drone``'s trip should have ended by its nominal takeoff and have not.

        ``drone`` takes off only once they have: then the waits its flight will meet are only for
        parts that nominally end while it flies, and it does not take off early to hover in the
        way. The rule keeps the waits free of cycles: whatever nominally ends before ``drone``'s
        takeoff cannot depend on ``drone``, whose every part starts later. (Holding a takeoff back
        for parts expected to end late *during* its flight could deadlock: those may wait for it.)
        ``ended(other, part)`` says what has ended.
        """
        early = self._due_before_takeoff.get(drone)
        if early is None:  # (the schedule is not changed once made: worked out once per drone)
            takeoff = self.starts[drone][0]
            due = {(o, j) for waits in self.after.get(drone, []) for o, j in waits if self.ends[o][j] <= takeoff}
            early = self._due_before_takeoff[drone] = sorted(due)
        return sorted({other for other, part in early if not ended(other, part)})

    def waits(self, drone: int) -> int:
        """How many parts of other drones ``drone``'s spans wait for (the orderings its flight enforces)."""
        return sum(len(w) for w in self.after.get(drone, []))


def parts(drone: int, trip: Trip, delay: float) -> list[Part]:
    """Every part of ``trip`` started with ``delay`` (the stay of ``trip.stretch`` stretches by it)."""
    stretch = trip.stretch
    out, t = [], 0.0 if stretch is not None else delay
    for k, span in enumerate(trip.spans):
        # A leg is at the sensing height (a climb or a descent passes through it), but for the
        # first span of a drone held up in the parking layer: it has no leg, it is up there.
        leg_up = span.up and k == 0
        slack = span.slack_cm
        leg = shape_of(span.a, span.b, leg_up, slack)
        out.append(Part(drone, 2 * k, span.a, span.b, t, t + span.travel_s, leg_up, leg, slack))
        end = t + span.duration_s + (delay if k == stretch else 0.0)
        stay = shape_of(span.b, span.b, span.up, slack)
        out.append(Part(drone, 2 * k + 1, span.b, span.b, t, end, span.up, stay, slack))
        t = end
    return out


def _overlap(p: Part, q: Part, gap_s: float) -> bool:
    """Whether two parts are less than ``gap_s`` apart in time (two instants at once do not count)."""
    return (p.end_s > p.start_s or q.end_s > q.start_s) and q.start_s - gap_s < p.end_s and p.start_s < q.end_s + gap_s


@dataclass(frozen=True)
class _Room:
    """What every placement is judged by: which parts come too close, and the time gap between them."""

    close: _Near
    gap_s: float


def _earliest(
    room: _Room, drone: int, trip: Trip, placed: list[Part], blocked: list[tuple[Point, float]], not_before: float
) -> float | None:
    """The least delay >= ``not_before`` at which ``trip`` keeps clear of every placed part (or None).

    A ground trip is shifted whole. An airborne one's parts up to its stretching stay are fixed
    in time (they must be clear as they are), the stay stretches by the delay (a placed part near
    it bounds the delay from above: it must have left before the other comes), and the rest is
    shifted. ``blocked`` are points held for good (where held drones not placed yet hover), each
    with its drone's slack.
    (Vectorised over the placed parts: this is where a schedule spends its time.)
    """
    close, gap_s = room.close, room.gap_s
    mine = parts(drone, trip, 0.0)
    for part in mine:
        if not part.up and any(close(part.a, part.b, p, p, part.slack_cm + slack) for p, slack in blocked):
            return None
    stretch = trip.stretch
    others = [q for q in placed if q.drone != drone]
    if stretch is None:
        # A part that ends (with the gap) by ``not_before`` forbids only delays below it: every
        # interval it forbids ends by then. A hundred trips ten at a time: most of them.
        others = [q for q in others if q.end_s + gap_s > not_before]
    if not others:
        return not_before
    table = close.hits(mine, close.geometry(others))
    start = np.array([q.start_s for q in others])
    end = np.array([q.end_s for q in others])
    lasting = end > start
    lows: list[np.ndarray] = []
    highs: list[np.ndarray] = []
    upper = math.inf
    for part, hit in zip(mine, table, strict=True):
        if not hit.any():
            continue
        if stretch is not None and part.index < 2 * stretch + 1:  # fixed in time: must be clear as it is
            both = hit & ((part.end_s > part.start_s) | lasting)
            if (both & (start - gap_s < part.end_s) & (part.start_s < end + gap_s)).any():
                return None
        elif stretch is not None and part.index == 2 * stretch + 1:  # the stay that stretches
            bound = hit & (part.start_s < end + gap_s)
            if bound.any():
                upper = min(upper, float((start[bound] - gap_s).min()) - part.end_s)
        else:
            both = hit if part.end_s > part.start_s else hit & lasting
            lows.append(start[both] - gap_s - part.end_s)
            highs.append(end[both] + gap_s - part.start_s)
    delay = not_before
    if lows:
        low, high = np.concatenate(lows), np.concatenate(highs)
        while True:  # step past every forbidden (open) interval ``delay`` falls in, until it falls in none
            inside = (low < delay) & (delay < high)
            if not inside.any():
                break
            delay = float(high[inside].max())
    return delay if delay <= upper else None


def _held_together(room: _Room, held: list[int], trips: dict[int, Trip]) -> dict[int, float] | None:
    """Delays for the held drones that let them all leave without one landing, or None.

    Each is placed, in order, against the ones placed and the others' trips as if they left at
    once; the result counts only if it holds up once every delay is known (a delay stretches a
    stay that the earlier ones were placed against). The common case: their routes pass where
    another one hovers only after it has left. Where it fails, ``schedule`` keeps the unplaced
    ones' spots blocked for good, as the safe fallback.
    """
    delays: dict[int, float] = {}
    placed: list[Part] = []
    close, gap_s = room.close, room.gap_s
    for drone in held:
        others = [p for o in held if o != drone and o not in delays for p in parts(o, trips[o], 0.0)]
        delay = _earliest(room, drone, trips[drone], placed + others, [], 0.0)
        if delay is None:
            return None
        delays[drone] = delay
        placed.extend(parts(drone, trips[drone], delay))
    for a, b in itertools.combinations(placed, 2):
        if a.drone != b.drone and close.parts(a, b) and _overlap(a, b, gap_s):
            return None
    return delays


@dataclass
class _Placement:
    delays: dict[int, float] = field(default_factory=dict)
    placed: list[Part] = field(default_factory=list)
    trips: dict[int, Trip] = field(default_factory=dict)
    parked: list[int] = field(default_factory=list)
    landed: list[int] = field(default_factory=list)

    @property
    def parked_wait_s(self) -> float:
        """How long the parked drones wait up there, in all (what a choice of whom to park costs)."""
        return sum(self.delays[d] for d in self.parked)


def _park(trip: Trip) -> Trip:
    here, slack = trip.spans[0].a, trip.spans[0].slack_cm
    climb = Span(here, here, PARK_CLIMB_S, 0.0, up=True, slack_cm=slack)
    descend = Span(here, here, PARK_CLIMB_S, 0.0, slack_cm=slack)
    return Trip([trip.spans[0], climb, descend, *trip.spans[1:]], airborne=True)


def _place_held(
    room: _Room,
    held: list[int],
    trips: dict[int, Trip],
    lookahead: bool,
    first_parked: int | None = None,
    base: tuple[Part, ...] = (),
) -> _Placement:
    """Place the held drones one by one, each as soon as its route keeps clear of the placed ones and
    of where the others still hover; when none can go, one climbs into the parking layer.

    Whom to park: with ``lookahead``, the one whose parking (the rest placed greedily after it)
    makes the parked drones wait least up there (a long wait there costs battery: it hovers);
    without, the first in order. A drone already up there never blocks anybody.
    """
    out = _Placement(placed=list(base), trips={d: trips[d] for d in held})
    trips = out.trips
    waiting = list(held)
    if first_parked is not None:
        trips[first_parked] = _park(trips[first_parked])
        out.parked.append(first_parked)
        waiting.remove(first_parked)
        out.placed.extend(parts(first_parked, trips[first_parked], 0.0)[:3])
    while waiting:
        for drone in waiting:
            blocked = [(trips[o].spans[0].a, trips[o].spans[0].slack_cm) for o in waiting
                       if o != drone and not trips[o].spans[0].up]  # fmt: skip
            delay = _earliest(room, drone, trips[drone], out.placed, blocked, 0.0)
            if delay is not None:
                break
        else:
            candidates = [d for d in waiting if not trips[d].spans[0].up]
            if not candidates:  # already up there, all of them: they wait there, in order
                drone = waiting[0]
                delay = _earliest(room, drone, trips[drone], out.placed, [], 0.0)
                assert delay is not None  # nothing else up there comes near it: it can always wait
            else:
                drone = candidates[0]
                if lookahead and len(candidates) > 1:

                    def cost(c: int) -> float:
                        rest = _place_held(room, waiting, trips, False, c, tuple(out.placed))
                        return rest.parked_wait_s

                    drone = min(candidates, key=cost)
                # Each one's way passes where another one hovers: it climbs out of the way at once,
                # into the parking layer, and comes down once the others are clear of its spot.
                trips[drone] = _park(trips[drone])
                out.parked.append(drone)
                waiting.remove(drone)
                out.placed.extend(parts(drone, trips[drone], 0.0)[:3])  # its spot, left by the climb at once
                continue
        waiting.remove(drone)
        out.delays[drone] = delay
        out.placed.extend(parts(drone, trips[drone], delay))
    for drone in out.parked:  # up there, out of everybody's way: down once its spot and route are clear
        out.placed = [p for p in out.placed if p.drone != drone]
        delay = _earliest(room, drone, trips[drone], out.placed, [], 0.0)
        if delay is None:  # (not expected: nothing placed comes near the parking layer) land instead
            here, slack = trips[drone].spans[0].a, trips[drone].spans[0].slack_cm
            spans = [Span(here, here, 0.0, 0.0, slack_cm=slack), Span(here, here, 0.0, LAND_S, slack_cm=slack)]
            trips[drone] = Trip(spans, airborne=True)
            out.landed.append(drone)
            delay = 0.0
        out.delays[drone] = delay
        out.placed.extend(parts(drone, trips[drone], delay))
    return out


def schedule(
    order: list[int],
    trips: dict[int, Trip],
    clearance_cm: float,
    gap_s: float = 1.0,
    max_airborne: int | None = None,
    close: _Near | None = None,
) -> Schedule:
    """The nominal schedule of the members ``order`` (the trip order: held drones first, then by id).

    Held drones are placed first (``_held_together``, else ``_place_held``: one by one, each as
    soon as its route keeps clear of the drones placed so far and of where the others still
    hover; if none can be placed, one parks). Then the ground trips, in order; with ``max_airborne``, a ground
    trip also waits for every trip at least ``max_airborne`` places ahead of it to land, exactly as
    ``TripGate`` lets it take off (a schedule that disagreed with the gate could deadlock).
    """
    if close is None:
        close = _Near(clearance_cm)
        close.prime(trips)
    return _finish(_place(_Room(close, gap_s), order, trips, max_airborne), close)


@dataclass
class _Placed:
    """Where ``_place`` put every trip: what ``_finish`` turns into a ``Schedule``."""

    trips: dict[int, Trip]
    delays: dict[int, float]
    placed: list[Part]
    parked: list[int]
    landed_in_place: list[int]
    end_s: float


def _place(room: _Room, order: list[int], trips: dict[int, Trip], max_airborne: int | None) -> _Placed:
    placed: list[Part] = []
    delays: dict[int, float] = {}
    trips = dict(trips)
    parked: list[int] = []
    landed: list[int] = []
    held = [d for d in order if d in trips and trips[d].airborne and trips[d].spans]
    hopeful = _held_together(room, held, trips)
    if hopeful is not None:
        for drone in held:
            delays[drone] = hopeful[drone]
            placed.extend(parts(drone, trips[drone], hopeful[drone]))
    else:
        placement = _place_held(room, held, trips, lookahead=True)
        delays.update(placement.delays)
        placed.extend(placement.placed)
        trips.update(placement.trips)
        parked, landed = placement.parked, placement.landed
    ends = {d: parts(d, trips[d], delays[d])[-1].end_s for d in delays}
    for drone in [d for d in order if d in trips and not trips[d].airborne and trips[d].spans]:
        index = order.index(drone)
        ahead = order[: max(0, index - max_airborne + 1)] if max_airborne is not None else []
        not_before = max((ends.get(d, 0.0) + room.gap_s for d in ahead), default=0.0)
        delay = _earliest(room, drone, trips[drone], placed, [], not_before)
        assert delay is not None  # a ground trip can always wait for the others to land
        delays[drone] = delay
        mine = parts(drone, trips[drone], delay)
        placed.extend(mine)
        ends[drone] = mine[-1].end_s
    return _Placed(trips, delays, placed, parked, landed, max(ends.values(), default=0.0))


def _finish(done: _Placed, close: _Near) -> Schedule:
    """The schedule of a placement: nominal starts and ends, and what each span waits for."""
    result = Schedule(parked=done.parked, landed_in_place=done.landed_in_place)
    # In (drone, part) order, so that each span's waits come out sorted; by when they begin, so
    # that a drone's questions go only to the parts that began before its last span.
    everyone = sorted(done.placed, key=lambda q: (q.drone, q.index))
    drones = np.array([q.drone for q in everyone], dtype=int)
    indexes = np.array([q.index for q in everyone], dtype=int)
    begins = np.array([q.start_s for q in everyone])
    theirs = close.geometry(everyone)
    for drone, delay in done.delays.items():
        trip = done.trips[drone]
        mine = parts(drone, trip, delay)
        result.trips[drone] = trip
        result.ends[drone] = [p.end_s for p in mine]
        result.starts[drone] = [p.start_s for p in mine[::2]]  # a span starts with its leg
        asked = np.flatnonzero((drones != drone) & (begins < mine[-2].start_s))  # (its last span's leg)
        rows = close.hits(mine, close.subset(theirs, asked)) if len(asked) else None
        waits: list[list[tuple[int, int]]] = []
        for k in range(len(trip.spans)):
            if rows is None:
                waits.append([])
                continue
            hit = asked[(rows[2 * k] | rows[2 * k + 1]) & (begins[asked] < mine[2 * k].start_s)]
            waits.append(list(zip(drones[hit].tolist(), indexes[hit].tolist(), strict=True)))
        result.after[drone] = waits
    return result


ORDERS_TRIED = 24
"""Trip orders ``best_schedule`` tries (the given one and seeded shuffles of the ground trips)."""


def best_schedule(
    order: list[int],
    trips: dict[int, Trip],
    clearance_cm: float,
    gap_s: float = 1.0,
    max_airborne: int | None = None,
    tries: int = ORDERS_TRIED,
) -> Schedule:
    """The shortest of the schedules of a few trip orders; every agent tries the same ones.

    Only when ``max_airborne`` does not bind (the gate then imposes no take-off order): the held
    drones stay first, the ground trips are shuffled with a fixed seed. With a binding
    ``max_airborne`` the order is the gate's and is not changed. Ties keep the earlier order.
    """
    close = _Near(clearance_cm)
    close.prime(trips)
    room = _Room(close, gap_s)
    best = _place(room, order, trips, max_airborne)
    flying = [d for d in order if d in trips and trips[d].spans]
    if max_airborne is None or max_airborne >= len(flying):
        held = [d for d in order if d in trips and trips[d].airborne]
        ground = [d for d in order if d not in held]
        rng = random.Random(len(order))
        for _ in range(tries - 1):
            rng.shuffle(ground)
            candidate = _place(room, held + ground, trips, max_airborne)
            if candidate.end_s < best.end_s:
                best = candidate
    return _finish(best, close)
