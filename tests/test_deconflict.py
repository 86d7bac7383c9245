"""The deconfliction rule on its own (sans-IO): spans, the nominal schedule, and the board's waits.

The flights are simulated here in drone time with durations that differ from the nominal ones
(each span 0.5x to 2x, drawn at random), the way real flights run late or early: whatever
happens, no two drones come closer than the separation and every trip ends (no deadlock).
"""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest

from swarmsense.drivers.base import MIN_GO_CM
from swarmsense.mission.flight.deconflict import (
    CELL_OVERHEAD_S,
    LAND_S,
    PIECE_CM,
    TAKEOFF_S,
    Span,
    Trip,
    TripRoute,
    _Near,
    best_schedule,
    leg_points,
    near,
    parts,
    schedule,
    segment_distance,
    trip_spans,
)
from swarmsense.mission.swarm.airspace_board import AirspaceBoard

SEPARATION = 25.0
CLEARANCE = 28.0
SPEED = 10.0


def _spans(start, points, hovers, pad, speed, airborne, up=False, piece_cm=PIECE_CM) -> list[Span]:
    """``trip_spans`` of a trip written out: the tests' routes read best as one line each."""
    route = TripRoute(pad, list(points), list(hovers), start if airborne else None, up)
    return trip_spans(route, speed, piece_cm)


def _body(trip: Trip, progress: int, round_id: str | None = None) -> dict:
    return {"round": round_id or "1", "spans": [s.to_wire() for s in trip.spans], "airborne": trip.airborne,
            "progress": progress}  # fmt: skip


def _random_trips(rng: random.Random, drones: int) -> dict[int, Trip]:
    pads = [(-15.0 + 30.0 * i, -15.0) for i in range(drones)]
    trips = {}
    for d in range(1, drones + 1):
        cells = [(rng.uniform(10, 160), rng.uniform(10, 110)) for _ in range(rng.randint(2, 5))]
        pad = pads[d - 1]
        trips[d] = Trip(_spans(pad, cells, [13.0] * len(cells), pad, SPEED, airborne=False))
    return trips


def _fly(board: AirspaceBoard, trips: dict[int, Trip], rng: random.Random, limit_s: float = 20000.0):
    """Fly every trip under the board's rule, in 0.1 s steps; (closest approach, end time)."""
    order = list(trips)
    progress = {d: (1 if trips[d].airborne else -1) for d in order}
    for d in order:
        board.feed(d, _body(trips[d], progress[d], board.round))
    trips = {d: board.claims[d].trip for d in order}  # as scheduled: a parked drone climbs first
    n = {d: len(trips[d].spans) for d in order}
    moving: dict[int, tuple[float, float, float]] = {}  # drone -> (began, arrive, leave)
    pace = {(d, k): rng.uniform(0.5, 2.0) for d in order for k in range(n[d])}
    closest, t = math.inf, 0.0
    while any(progress[d] < 2 * n[d] for d in order):
        assert t < limit_s, f"deadlock: progress {progress}"
        for d in order:
            if progress[d] >= 2 * n[d]:
                continue
            if d in moving:
                began, arrive, leave = moving[d]
                k = progress[d] // 2
                if progress[d] % 2 == 0 and t >= arrive:
                    progress[d] += 1
                    board.feed(d, _body(trips[d], progress[d], board.round))
                if progress[d] % 2 == 1 and t >= leave:
                    del moving[d]
                    if k == n[d] - 1:
                        progress[d] = 2 * n[d]  # landed
                        board.feed(d, _body(trips[d], progress[d], board.round))
                continue
            k = (progress[d] + 1) // 2  # the next span to start
            allowed = board.may_take_off(d)[0] if k == 0 and not trips[d].airborne else board.may_start(d, k)[0]
            if allowed:
                span, f = trips[d].spans[k], pace[(d, k)]
                progress[d] = 2 * k
                board.feed(d, _body(trips[d], progress[d], board.round))
                moving[d] = (t, t + span.travel_s * f, t + span.duration_s * f)
        at = {}
        for d in order:
            if progress[d] < 0 or progress[d] >= 2 * n[d]:
                continue  # on the ground
            k = progress[d] // 2
            span = trips[d].spans[k]
            if progress[d] % 2 == 0 and d in moving:
                began, arrive, _ = moving[d]
                share = 1.0 if arrive <= began else min(1.0, (t - began) / (arrive - began))
                at[d] = (span.a[0] + (span.b[0] - span.a[0]) * share, span.a[1] + (span.b[1] - span.a[1]) * share)
            elif not span.up:
                at[d] = span.b  # (up in the parking layer it is clear of everybody)
        for a, b in itertools.combinations(sorted(at), 2):
            closest = min(closest, math.dist(at[a], at[b]))
        t += 0.1
    return closest, t


def test_segment_distance_is_zero_where_legs_cross_and_the_gap_where_they_run_side_by_side():
    assert segment_distance((0, 0), (10, 10), (0, 10), (10, 0)) == 0.0
    assert segment_distance((0, 0), (10, 0), (0, 5), (10, 5)) == pytest.approx(5.0)
    assert segment_distance((0, 0), (10, 0), (13, 4), (13, 4)) == pytest.approx(5.0)  # a point past the end


def test_a_ground_trip_starts_with_its_takeoff_and_ends_with_the_leg_home_and_the_landing():
    spans = _spans((0, -20), [(10, 10), (40, 10)], [13.0, 5.0], (0, -20), SPEED, airborne=False)
    assert spans[0] == Span((0, -20), (0, -20), TAKEOFF_S, 0.0)
    assert spans[1].a == (0, -20) and spans[1].b == (10, 10)
    assert spans[1].travel_s == pytest.approx(math.dist((0, -20), (10, 10)) / SPEED)
    assert spans[-1].b == (0, -20) and spans[-1].hover_s == LAND_S
    held = _spans((40, 10), [], [], (0, -20), SPEED, airborne=True)
    assert held[0].travel_s == 0 and held[0].a == held[0].b == (40, 10) and held[-1].b == (0, -20)  # home
    assert _spans((0, -20), [], [], (0, -20), SPEED, airborne=False) == []  # stays on the ground


def test_a_long_leg_is_claimed_in_pieces_each_one_a_go_a_tello_flies():
    pieces = leg_points((0.0, 20.0), (150.0, 20.0), 50.0)
    assert pieces == [(50.0, 20.0), (100.0, 20.0), (150.0, 20.0)]
    assert len(leg_points((0.0, 20.0), (150.0, 20.0))) == math.ceil(150.0 / PIECE_CM)
    assert leg_points((0.0, 20.0), (150.0, 20.0), None) == [(150.0, 20.0)]  # whole
    assert leg_points((0.0, 0.0), (42.0, 29.5)) == [(42.0, 29.5)]  # a neighbour's cell: one piece
    # 40 x 40 cm would make two pieces of 20 x 20: no Tello flies a go that short, so it stays whole.
    assert leg_points((0.0, 0.0), (40.0, 40.0)) == [(40.0, 40.0)]
    rng = random.Random(3)
    for _ in range(300):
        a = (rng.uniform(-20, 200), rng.uniform(-20, 200))
        b = (rng.uniform(-20, 200), rng.uniform(-20, 200))
        ends = leg_points(a, b)
        assert ends[-1] == b
        axis = max(abs(b[0] - a[0]), abs(b[1] - a[1]))
        if len(ends) > 1:  # every piece a go a Tello flies
            assert axis / len(ends) >= MIN_GO_CM + 2 - 1e-9
        if math.dist(a, b) / len(ends) > PIECE_CM + 1e-9:  # longer than a piece: only as one more would be too short
            assert axis / (len(ends) + 1) < MIN_GO_CM + 2
        here = a
        for end in ends:  # equal pieces along the line
            assert math.dist(here, end) == pytest.approx(math.dist(a, b) / len(ends))
            here = end
    spans = _spans((0.0, 20.0), [(150.0, 20.0)], [13.0], (0.0, 20.0), SPEED, airborne=False, piece_cm=50.0)
    assert [s.b for s in spans[1:4]] == pieces and [s.hover_s for s in spans[1:4]] == [0, 0, 13.0 + CELL_OVERHEAD_S]
    assert [s.b for s in spans[4:]] == [(100.0, 20.0), (50.0, 20.0), (0.0, 20.0)] and spans[-1].hover_s == LAND_S
    assert sum(s.travel_s for s in spans[1:]) == pytest.approx(300.0 / SPEED)  # the same line, the same time


def test_the_table_of_near_pairs_agrees_with_near_bit_for_bit_also_at_the_clearance():
    rng = random.Random(11)
    points = [(rng.uniform(0, 160), rng.uniform(0, 120)) for _ in range(25)]
    points += [(0.0, 0.0), (100.0, 0.0), (0.0, CLEARANCE), (100.0, CLEARANCE), (50.0, CLEARANCE + 1e-9)]
    spans = [Span(a, b, 1.0, 1.0) for a, b in zip(points, points[1:] + points[:1], strict=True)]
    spans += [Span((0.0, 0.0), (100.0, 0.0), 1.0, 1.0), Span((0.0, CLEARANCE), (100.0, CLEARANCE), 1.0, 1.0)]
    table = _Near(CLEARANCE)
    table.prime({1: Trip(spans)})
    shapes = [(s.a, s.b) for s in spans] + [(s.b, s.b) for s in spans]
    laid = [parts(1, Trip([Span(a, b, 1.0, 1.0)]), 0.0)[0] for a, b in shapes]
    for p in laid:
        for q in laid:
            assert table.parts(p, q) == near(p.a, p.b, q.a, q.b, CLEARANCE), (p, q)
    # Two parallel lines exactly the clearance apart are not near; a hair closer they are.
    assert not near((0.0, 0.0), (100.0, 0.0), (0.0, CLEARANCE), (100.0, CLEARANCE), CLEARANCE)
    assert near((0.0, 0.0), (100.0, 0.0), (0.0, CLEARANCE - 1e-9), (100.0, CLEARANCE - 1e-9), CLEARANCE)


def test_pieces_let_a_drone_waiting_for_a_long_leg_go_once_that_leg_has_passed_it():
    # Drone 1 flies a long line out to its cell at the far end; drone 2 senses a cell under the
    # line's start. Claimed whole, drone 2 waits until drone 1 is at the far end; in pieces, only
    # until the first piece has passed.
    line = dict(points=[(200.0, 60.0)], hovers=[13.0], pad=(0.0, 40.0))
    one = {piece: _spans(line["pad"], line["points"], line["hovers"], line["pad"], SPEED, False, piece_cm=piece)
           for piece in (None, PIECE_CM)}  # fmt: skip
    two = {piece: _spans((30.0, 0.0), [(30.0, 60.0)], [13.0], (30.0, 0.0), SPEED, False, piece_cm=piece)
           for piece in (None, PIECE_CM)}  # fmt: skip
    whole = schedule([1, 2], {1: Trip(one[None]), 2: Trip(two[None])}, CLEARANCE)
    pieces = schedule([1, 2], {1: Trip(one[PIECE_CM]), 2: Trip(two[PIECE_CM])}, CLEARANCE)
    assert whole.starts[2][0] > 0 and pieces.starts[2][0] > 0  # drone 2 waits either way
    assert pieces.starts[2][0] < whole.starts[2][0] - 10.0  # but for one piece, not the whole leg
    assert pieces.end_s < whole.end_s


def test_two_trips_that_cross_are_apart_in_time_in_the_schedule_and_the_later_one_waits():
    # Head-on on one line: drone 1 from the left to the right end and back, drone 2 the other way.
    left, right = (-20.0, 20.0), (140.0, 20.0)
    one = Trip(_spans(left, [(30, 20), (90, 20)], [13, 13], left, SPEED, False))
    two = Trip(_spans(right, [(90, 20), (30, 20)], [13, 13], right, SPEED, False))
    plan = schedule([1, 2], {1: one, 2: two}, CLEARANCE)
    assert plan.starts[1][0] == 0 and plan.starts[2][0] > 0  # id order: drone 2 is the one that waits
    assert plan.after[1] == [[] for _ in one.spans]  # drone 1 waits for nobody
    assert any(plan.after[2])
    for mine in parts(2, two, plan.starts[2][0]):
        for theirs in parts(1, one, 0.0):
            if segment_distance(mine.a, mine.b, theirs.a, theirs.b) < CLEARANCE:
                assert mine.end_s <= theirs.start_s - 1.0 or theirs.end_s <= mine.start_s - 1.0


@pytest.mark.parametrize("seed", range(6))
def test_near_parts_of_a_schedule_never_overlap_in_time(seed):
    trips = _random_trips(random.Random(seed), 6)
    plan = best_schedule(list(trips), trips, CLEARANCE, tries=4)
    placed = [p for d in trips for p in parts(d, plan.trips[d], plan.starts[d][0])]
    for a, b in itertools.combinations(placed, 2):
        if a.drone != b.drone and segment_distance(a.a, a.b, b.a, b.b) < CLEARANCE:
            assert a.end_s <= b.start_s - 1.0 + 1e-9 or b.end_s <= a.start_s - 1.0 + 1e-9, (a, b)


@pytest.mark.parametrize("seed", range(8))
def test_flights_running_late_or_early_keep_apart_and_all_finish(seed):
    rng = random.Random(100 + seed)
    trips = _random_trips(rng, 6)
    board = AirspaceBoard(CLEARANCE, max_airborne=6, time_factor=1.0)
    board.start_round("1", list(trips))
    closest, _ = _fly(board, trips, rng)
    assert closest >= SEPARATION


@pytest.mark.parametrize("seed", range(6))
def test_held_drones_and_ground_trips_of_a_replanning_round_keep_apart_and_all_finish(seed):
    rng = random.Random(200 + seed)
    trips = _random_trips(rng, 3)
    spots: list[tuple[float, float]] = []
    while len(spots) < 4:  # where four held drones hover, apart as a schedule leaves them
        spot = (rng.uniform(10, 160), rng.uniform(10, 110))
        if all(math.dist(spot, other) >= CLEARANCE for other in spots):
            spots.append(spot)
    for d, spot in enumerate(spots, start=4):
        cells = [(rng.uniform(10, 160), rng.uniform(10, 110)) for _ in range(rng.randint(1, 3))]
        pad = (-15.0 + 30.0 * d, -15.0)
        trips[d] = Trip(_spans(spot, cells, [13.0] * len(cells), pad, SPEED, airborne=True), airborne=True)
    order = [4, 5, 6, 7, 1, 2, 3]  # the trip order: the held drones first
    board = AirspaceBoard(CLEARANCE, max_airborne=7, time_factor=1.0)
    board.start_round("2", order)
    closest, _ = _fly(board, {d: trips[d] for d in order}, rng)
    assert closest >= SEPARATION


def test_without_the_rule_the_same_flights_come_closer_than_the_separation():
    """The simulation above can fail: every drone flies at once, and they meet."""
    rng = random.Random(100)
    trips = _random_trips(rng, 6)
    board = AirspaceBoard(CLEARANCE, max_airborne=6, time_factor=1.0)
    board.start_round("1", list(trips))
    board.may_start = lambda drone, span: (True, "")  # type: ignore[method-assign]
    board.may_take_off = lambda drone: (True, "")  # type: ignore[method-assign]
    closest, _ = _fly(board, trips, rng)
    assert closest < SEPARATION


def test_held_drones_in_each_others_way_both_ways_park_one_above_the_other_ones_way():
    # Each held drone's way home passes over where the other hovers at once: no order lets both go.
    one = Trip(_spans((30, 20), [], [], (90, 20), SPEED, airborne=True), airborne=True)
    two = Trip(_spans((90, 20), [], [], (30, 20), SPEED, airborne=True), airborne=True)
    plan = schedule([1, 2], {1: one, 2: two}, CLEARANCE)
    assert plan.parked == [1] and plan.landed_in_place == []
    climb, descend = plan.trips[1].spans[1:3]
    assert climb.a == climb.b == descend.a == descend.b == (30, 20) and climb.up and not descend.up
    assert plan.trips[1].spans[3:] == one.spans[1:]  # then its own way home, after drone 2 passed
    assert plan.starts[1][2] > plan.starts[2][1]  # it comes down once drone 2 has gone by
    closest, _ = _fly_board_of({1: one, 2: two})
    assert closest >= SEPARATION


def test_held_drones_whose_routes_pass_each_others_spots_only_after_they_left_both_fly_on():
    # Drone 1 passes drone 2's spot ~7 s after leaving; drone 2 reaches drone 1's only ~30 s later.
    one = Trip(_spans((10, 20), [(150, 20)], [3.0], (150, -20), SPEED, airborne=True), airborne=True)
    two = Trip(_spans((80, 20), [(80, 100), (10, 100), (10, 20)], [3.0] * 3, (10, -20), SPEED, True), True)
    plan = schedule([1, 2], {1: one, 2: two}, CLEARANCE)
    assert plan.landed_in_place == []
    closest, _ = _fly_board_of({1: one, 2: two})
    assert closest >= SEPARATION


def test_a_drone_held_up_in_the_parking_layer_comes_down_only_once_the_one_below_has_left():
    # A hold caught drone 1 up in the parking layer, 10 cm beside where drone 2 hovers below.
    one = Trip(_spans((60, 20), [(150, 20)], [3.0], (150, -20), SPEED, airborne=True, up=True), airborne=True)
    two = Trip(_spans((60, 30), [(60, 100)], [3.0], (60, 140), SPEED, airborne=True), airborne=True)
    assert one.spans[0].up and not one.spans[1].up and one.spans[1].a == one.spans[1].b == (60, 20)
    plan = schedule([1, 2], {1: one, 2: two}, CLEARANCE)
    assert plan.parked == [] and plan.landed_in_place == []
    assert plan.starts[1][1] > plan.starts[2][1]  # its descent after drone 2 has gone
    closest, _ = _fly_board_of({1: one, 2: two})
    assert closest >= SEPARATION


def _fly_board_of(trips: dict[int, Trip]):
    board = AirspaceBoard(CLEARANCE, max_airborne=len(trips), time_factor=1.0)
    board.start_round("1", list(trips))
    return _fly(board, trips, random.Random(0))


def test_a_held_drone_whose_route_crosses_another_ones_spot_goes_after_it_has_left():
    # Drone 2 hovers on drone 1's way; drone 2's own way is clear: drone 2 goes first, then drone 1.
    one = Trip(_spans((10, 20), [(150, 20)], [5.0], (10, -20), SPEED, airborne=True), airborne=True)
    two = Trip(_spans((80, 20), [(80, 100)], [5.0], (80, 140), SPEED, airborne=True), airborne=True)
    plan = schedule([1, 2], {1: one, 2: two}, CLEARANCE)
    assert plan.landed_in_place == []
    assert plan.starts[1][1] > plan.starts[2][1]  # drone 1 leaves its spot after drone 2 left its own
    closest, _ = _fly_board_of({1: one, 2: two})
    assert closest >= SEPARATION


def test_max_airborne_in_the_schedule_is_the_trip_gates_rule():
    far = [Trip(_spans((x, -15.0), [(x, 60.0)], [13.0], (x, -15.0), SPEED, False)) for x in (0.0, 200.0, 400.0)]
    plan = schedule([1, 2, 3], dict(zip((1, 2, 3), far, strict=True)), CLEARANCE, max_airborne=2)
    landed_1 = plan.starts[1][-1] + far[0].spans[-1].duration_s
    assert plan.starts[2][0] == 0 and plan.starts[3][0] >= landed_1  # 3 takes off once 1 has landed


def test_the_board_drops_and_counts_malformed_claims_and_ignores_older_progress():
    trips = _random_trips(random.Random(3), 2)
    board = AirspaceBoard(CLEARANCE, max_airborne=2, time_factor=1.0)
    board.start_round("1", [1, 2])
    for bad in ({"round": "1"}, {"round": "1", "spans": [[1, 2, 3]], "airborne": False, "progress": 0},
                {"round": "1", "spans": [[0, 0, 0, 0, -1, 0]], "airborne": False, "progress": 0},
                {"round": "1", "spans": [], "airborne": False, "progress": 7}):  # fmt: skip
        board.feed(1, bad)
    assert board.dropped == 4 and board.schedule is None
    board.feed(1, _body(trips[1], 2))
    board.feed(1, _body(trips[1], 0))  # late: an older message
    assert board.stale == 1 and board.claims[1].progress == 2
    board.feed(2, _body(trips[2], -1, round_id="2"))  # a round this board has not begun: kept
    assert board.schedule is None
    board.start_round("2", [1, 2])
    assert 2 in board.claims and board.schedule is None  # replayed; drone 1's claim for round 2 still to come


def test_a_frozen_drone_keeps_its_space_until_it_has_surely_landed_by_itself():
    # Drone 1 failed while flying its first leg; drone 2's first leg crosses it.
    one = Trip(_spans((-20.0, 20.0), [(140.0, 20.0)], [13.0], (-20.0, 20.0), SPEED, False))
    two = Trip(_spans((60.0, -20.0), [(60.0, 100.0)], [13.0], (60.0, -20.0), SPEED, False))
    board = AirspaceBoard(CLEARANCE, max_airborne=2, time_factor=1e6)  # FROZEN_S passes in ~30 us
    board.start_round("1", [1, 2])
    board.feed(1, _body(one, 2))
    board.feed(2, _body(two, -1))
    board.time_factor = 1e-3  # ... or in ~8 hours: frozen for the whole test
    board.freeze(1)
    assert board.may_start(2, 1) == (False, "drones 1")
    board.frozen[1].until = 0.0  # the Tello's auto-land has surely brought it down
    assert board.may_start(2, 1)[0]


def test_a_large_fleet_worked_out_pair_by_pair_gets_the_schedule_of_the_table(tmp_path):
    """Beyond ``DENSE_MAX`` geometries ``_Near`` keeps no table: the same schedule, bit for bit."""
    from swarmsense.mission.flight import deconflict
    from swarmsense.mission.model.grid import Grid, pad_cm
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.model.plans import generate_plans
    from swarmsense.mission.model.scaled import scaled_mission

    path = tmp_path / "m.toml"
    path.write_text(scaled_mission(30, max_airborne=10), encoding="utf-8")
    mission = load_mission(path)
    grid = Grid.of(mission.map)
    trips = {}
    for d in mission.fleet.ids:
        plan = generate_plans(mission, d, seed=1)[d % 16]
        pad = pad_cm(mission, d)
        points = [grid.centre_cm(c) for c in plan.route]
        hovers = [float(plan.hover[c]) for c in plan.route]
        trips[d] = Trip(_spans(pad, points, hovers, pad, 10.0, False))
    made = {}
    for dense_max in (10**9, 0):
        close = deconflict._Near(mission.execution.clearance_cm, dense_max=dense_max)
        close.prime(trips)
        assert close.dense == (dense_max > 0)
        made[dense_max] = schedule(mission.fleet.ids, trips, mission.execution.clearance_cm, 1.0, 10, close=close)
    table, pairs = made[10**9], made[0]
    assert (table.starts, table.ends, table.after) == (pairs.starts, pairs.ends, pairs.after)
    assert sum(table.waits(d) for d in table.after) > 1000  # the trips do meet


def test_the_table_worked_out_in_blocks_equals_the_scalar_near(monkeypatch):
    from swarmsense.mission.flight import deconflict

    monkeypatch.setattr(deconflict, "ROWS_PER_BLOCK", 3)
    rng = np.random.default_rng(5)
    ends = [((float(x0), float(y0)), (float(x1), float(y1))) for x0, y0, x1, y1 in rng.uniform(0, 200, (20, 4))]
    slacks = [float(v) for v in rng.choice([0.0, 0.0, 4.5, 12.0], 20)]  # each part's own uncertainty, or none
    close = deconflict._Near(28.0)
    close._add([(deconflict.shape_of(a, b, False, s), a, b, False, s) for (a, b), s in zip(ends, slacks, strict=True)])
    for i, (a, b) in enumerate(ends):
        for j, (c, d) in enumerate(ends):
            assert close.matrix[i, j] == deconflict.near(a, b, c, d, 28.0 + slacks[i] + slacks[j])


@pytest.mark.parametrize("seed", range(4))
def test_each_span_waits_for_exactly_the_near_parts_that_began_before_it_in_order(seed):
    """``Schedule.after`` by its definition, pair by pair: the other drones' parts near the span's
    leg or stay that nominally begin before the span does, sorted by (drone, part)."""
    trips = _random_trips(random.Random(40 + seed), 7)
    plan = best_schedule(list(trips), trips, CLEARANCE, tries=2)
    placed = {d: parts(d, plan.trips[d], plan.starts[d][0]) for d in trips}
    for d in trips:
        for k in range(len(plan.trips[d].spans)):
            leg, stay = placed[d][2 * k], placed[d][2 * k + 1]
            expected = sorted(
                (q.drone, q.index)
                for o in trips if o != d for q in placed[o]
                if q.start_s < leg.start_s
                and any(m.up == q.up and near(m.a, m.b, q.a, q.b, CLEARANCE + m.slack_cm + q.slack_cm)
                        for m in (leg, stay))
            )  # fmt: skip
            assert plan.after[d][k] == expected, (d, k)
