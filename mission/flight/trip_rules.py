"""A trip's decisions, apart from the drone: what state it is in, which ``go`` steps come next, when
it holds, parks, flies home, lands where it is or at the reserve, and what a measurement means.

Pure: no drone, no clock, no event loop. ``TripRules`` keeps the trip's state (``TripState``,
one explicit record instead of flags spread over the flight) and its energy book, and answers
the flight executor's questions (``mission.flight.executor.Flight``, the async shell that talks
to the drone and does what the answers say). So every decision can be tested in microseconds,
and read in one place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from swarmsense.drivers.base import LONGEST_SILENCE_S, MIN_GO_CM

MAX_GO_CM = 500
UNPLANNED_PERCENT = 3.0
"""Percent of the pack a trip uses that no plan holds: the takeoff and climb, and the 1 % steps of
the battery reading. Measured energy beyond the plan by less than this is not drift."""

FlightState = Literal["waiting", "flying", "sensing", "holding", "waiting-airspace", "landed", "failed"]
"""What a flight is doing, as telemetry shows it: on the ground before its trip ("waiting"), in the
air on a leg ("flying"), hovering at a cell ("sensing"), hovering between two rounds ("holding"),
hovering until the shared airspace lets it go on ("waiting-airspace"), and its two ends."""

HOLDS_IN: frozenset[FlightState] = frozenset({"flying", "sensing", "holding", "waiting-airspace"})
"""The states in which a re-plan's hold request is taken: every airborne one. A drone waiting for
the airspace holds too: it is already hovering in place, and the schedule it waits on belongs to
the round that is being re-planned (the next round's schedule places it where it hovers)."""

LANDS_AT_ONCE_IN: frozenset[FlightState] = frozenset({"flying", "sensing", "holding"})
"""The states in which ``land_now`` sends its landing at once. A drone waiting for the airspace is
in none of them: its wait looks at ``stop_reason`` at least every ``AIRSPACE_POLL_S`` and ends in
the stop, which sends the landing then (tested: tests/test_trip_policy.py)."""

Point = tuple[float, float]


@dataclass
class TripState:
    """Where a trip stands: the one record its decisions read and change."""

    phase: FlightState = "waiting"
    started: bool = False
    """The takeoff command went out (a drone on the ground re-plans without taking off)."""
    stop_reason: str | None = None
    """Set by a land-all or an emergency: "land-all", "emergency" (or another operator's reason)."""
    hold_requested: bool = False
    """The swarm re-plans: the trip stops at the next cell boundary (or cuts a hover short)."""
    held: bool = False
    """Its last leg ended in a hold; ``resume`` or ``go_home`` takes it on."""
    returning: bool = False
    """While held, a failsafe (the reserve, a silent drone) took it down: its leg is the result."""
    parked_up: bool = False
    """Up in the parking layer (a hold came while it waited there): it comes down first on resuming."""
    drift_reported: bool = False


@dataclass(frozen=True)
class GoStep:
    """One ``go``: its forward and left components (cm, body frame at heading 0), and where it ends."""

    forward: int
    left: int
    end: Point
    metres: float


AirspaceVerdict = Literal["go", "no way through", "overdue", "hold", "stop", "check reserve", "wait"]
"""What a drone waiting to start a span does now: fly it; land where it is (its route has no way
through; no word came from the drone it waits for; an operator's stop); end its wait in a hold; or
go on waiting (after a look at the battery reserve, unless it hovers up in the parking layer)."""

StopManner = Literal["on the ground", "land here", "fly home and land", "land now"]
"""How a trip ends on purpose: it never took off; it lands where it is (a shared airspace, where
the way home is another drone's); it flies home first (the battery reserve, alone in the air); or
it lands at once (an operator's land-all: the landing ``land_now`` sent, or one sent now)."""


def split_move(dx: float, dy: float, speed_cm_s: float | None = None) -> list[tuple[int, int]]:
    """A map displacement (cm) as ``go`` steps of at most 500 cm per axis, in whole cm.

    With ``speed_cm_s``, also steps of at most ``LONGEST_SILENCE_S`` each (a Tello that hears no
    command for 15 s lands, and whether a motion's own time counts is not documented): at the
    paper's 10 cm/s, at most 1 m per ``go``. The route, its length and its energy stay the same.
    """
    steps = max(1, math.ceil(max(abs(dx), abs(dy)) / MAX_GO_CM))
    longest = math.inf if speed_cm_s is None else speed_cm_s * LONGEST_SILENCE_S
    if speed_cm_s is not None:
        steps = max(steps, math.ceil(math.hypot(dx, dy) / longest))
    while True:  # (bounded: each more step shortens every part; two more at most in practice)
        parts = _whole_cm_parts(dx, dy, steps)
        # Whole cm can make a part longer than its share: (57.6, -81.6) is 99.9 cm, (58, -82) 100.4,
        # 10.04 s at 10 cm/s, which the driver refuses (an operator's re-plan failed a drone on it).
        if all(math.hypot(x, y) <= longest for x, y in parts):
            return parts
        steps += 1


def _whole_cm_parts(dx: float, dy: float, steps: int) -> list[tuple[int, int]]:
    """``steps`` equal parts of a displacement, in whole cm, adding up to its rounded total."""
    parts = []
    done_x = done_y = 0
    for k in range(1, steps + 1):
        x, y = round(dx * k / steps), round(dy * k / steps)
        parts.append((x - done_x, y - done_y))
        done_x, done_y = x, y
    return parts


def go_steps(flown: Point, target: Point, speed_cm_s: float) -> list[GoStep]:
    """The ``go`` commands from where the drone really is (``flown``) to ``target`` (map frame, cm).

    The drone faces the map's +rows, so ``go``'s forward axis is the map's y and its left axis
    the map's -x. A step of 20 cm or less on every axis is left out: a Tello cannot fly it (the
    same cell, or a rounding remainder).
    """
    x, y = flown
    steps = []
    for step_x, step_y in split_move(target[0] - x, target[1] - y, speed_cm_s):
        forward, left = step_y, -step_x
        if max(abs(forward), abs(left)) <= MIN_GO_CM:
            continue
        x, y = x + step_x, y + step_y
        steps.append(GoStep(forward, left, (x, y), math.hypot(step_x, step_y) / 100.0))
    return steps


def descent_to(height_cm: int, sensing_height_cm: float) -> int:
    """After the takeoff: the cm to go down to the sensing height (< 0: up), or 0 when it is nearer
    than a Tello can move (``down``/``up`` take 20 cm or more)."""
    descend = height_cm - int(sensing_height_cm)
    return descend if abs(descend) >= MIN_GO_CM else 0


@dataclass(frozen=True)
class Pack:
    """What the rules know of the drone's battery and power: the pack's energy, the reserve (%), the
    drift that is worth a re-plan (%), and the model's powers and speed."""

    capacity_j: float
    reserve_percent: float
    drift_percent: float
    hover_w: float
    maneuver_w: float
    ground_speed_mps: float
    move_share: float = 0.0
    """How far a move may end off, as a share of its length (``execution.move_error_percent``)."""
    hover_cm_s: float = 0.0
    """How fast a hover may wander (``execution.hover_drift_cm_s``)."""


class TripRules:
    """A trip's state, its energy book and every decision the executor asks of them."""

    def __init__(self, pack: Pack) -> None:
        self.pack = pack
        self.state = TripState()
        self.energy_planned_j = 0.0
        """Model energy of what was flown and hovered as planned so far."""
        self.holding_j = 0.0
        """Model energy of hovering in no plan: held while the swarm re-planned, waiting for the
        airspace, waiting for a late frame. Expected, so it is not drift."""
        self.battery_start: int | None = None
        self.uncertainty_cm = 0.0
        """How far the drone may be from where it believes (bounds added up since its last fix, as
        the schedule's ``Drift`` counts them): what a held drone's next spans start with."""

    # ------------------------------------------------------------------ the energy book
    def measured_j(self, battery_start: int, battery_end: int) -> float:
        """Measured energy: the battery's drop in whole percent x the pack's energy."""
        return (battery_start - battery_end) * self.pack.capacity_j / 100.0

    def leg_j(self, metres: float) -> float:
        return self.pack.maneuver_w * metres / self.pack.ground_speed_mps

    def hovered(self, seconds: float, planned: bool) -> None:
        """Count ``seconds`` of hovering: in the plan (sensing) or in none (holding, waiting)."""
        if planned:
            self.energy_planned_j += self.pack.hover_w * seconds
        else:
            self.holding_j += self.pack.hover_w * seconds
        self.uncertainty_cm += self.pack.hover_cm_s * seconds

    def moved(self, cm: float) -> None:
        """A move of ``cm`` was flown: the position may be that much more off."""
        self.uncertainty_cm += self.pack.move_share * cm

    def corrected(self, seconds: float, residual_cm: float) -> None:
        """A fix (and its correction, ``seconds`` in no plan): the drone is within ``residual_cm``."""
        self.holding_j += self.pack.maneuver_w * seconds
        self.uncertainty_cm = residual_cm

    def lost(self, fix_cm: float, margin_cm: float) -> bool:
        """No fix at a cell, in a shared airspace whose claims count on one there: whether the drone
        may be further from where it believes than its claims allow (each counts ``fix_cm`` from a
        fix on, and the schedule keeps ``margin_cm`` of clearance to spare)."""
        return self.uncertainty_cm > fix_cm + margin_cm

    def drain_factor(self, battery: int) -> float:
        """How many times faster than the model the battery has drained on this flight (at least 1).

        Measured energy less the allowance for what no plan holds (takeoff, the 1 % steps of the
        reading), over the energy expected so far; 1 until the drone has used more than that.
        """
        expected = self.energy_planned_j + self.holding_j
        if self.battery_start is None or expected <= 0:
            return 1.0
        allowance = UNPLANNED_PERCENT * self.pack.capacity_j / 100
        return max(1.0, (self.measured_j(self.battery_start, battery) - allowance) / expected)

    def below_reserve(self, battery: int, home_m: float) -> bool:
        """At or below the reserve, raised by the extra a home flight of ``home_m`` costs at the measured drain.

        The reserve is sized for flying home as the model says; a battery draining k times faster
        also needs (k - 1) x the model's home leg on top, or it empties on the way (seen at 4x).
        With the model holding (k = 1) this is the plain reserve.
        """
        extra = (self.drain_factor(battery) - 1.0) * self.leg_j(home_m)
        return battery <= self.pack.reserve_percent + 100 * extra / self.pack.capacity_j

    def affordable(self, plan_j: float, battery: int) -> bool:
        """In the air, before a new plan: the battery now covers it (at the measured drain) and the reserve.

        The plan was drawn from the battery when the round began; a drone draining faster than
        the model (the reason it re-planned, often) may have spent that margin while it held.
        """
        capacity = self.pack.capacity_j
        needed = plan_j * self.drain_factor(battery) + self.pack.reserve_percent / 100 * capacity
        return battery / 100 * capacity >= needed

    def drifted(self, battery: int, mission_s: float, cells_sensed: int) -> bool:
        """Once per trip: measured energy well above the plan so far is worth a re-plan.

        Hovering in no plan counts as expected. So does a trip that only takes longer than its plan
        (the moments between two commands, a host short of CPU at x50: ~2 drone s per command with a
        hundred drones on 2 cores): at the model's least power for the time flown, it is the power
        that drifted, not the time.
        """
        if self.state.drift_reported or self.battery_start is None or cells_sensed < 2:
            return False
        pack = self.pack
        measured = self.measured_j(self.battery_start, battery)
        expected = max(self.energy_planned_j + self.holding_j, min(pack.hover_w, pack.maneuver_w) * mission_s)
        allowed = expected * (1 + pack.drift_percent / 100) + UNPLANNED_PERCENT * pack.capacity_j / 100
        if self.energy_planned_j > 0 and measured > allowed:
            self.state.drift_reported = True
            return True
        return False

    # ------------------------------------------------------------------ stopping
    def stop_reason_now(self, battery: int | None, home_m: float) -> str | None:
        """Why the trip must stop before its next step (an operator's stop, the battery reserve), or None."""
        if self.state.stop_reason is not None:
            return self.state.stop_reason
        if battery is not None and self.below_reserve(battery, home_m):
            return "battery reserve"
        return None

    def land_now(self, reason: str, emergency: bool) -> bool:
        """An operator's stop (land-all, or an emergency): whether the landing goes out at once.

        In the air on a leg, at a cell or held it does; on the ground before the takeoff the trip
        does not start; waiting for the airspace, the wait sees the stop within a poll and lands.
        """
        self.state.stop_reason = "emergency" if emergency else reason
        return self.state.phase in LANDS_AT_ONCE_IN

    def stop_manner(self, reason: str, shared_airspace: bool, has_state: bool) -> StopManner:
        """How the trip ends for ``reason`` (see ``StopManner``)."""
        if not self.state.started:
            return "on the ground"
        if self.state.stop_reason is None and has_state and shared_airspace:
            return "land here"  # the reserve, or an airspace that cannot be flown: in its own space
        if reason == "battery reserve":
            return "fly home and land"
        return "land now"

    # ------------------------------------------------------------------ holding and the airspace
    def request_hold(self) -> bool:
        """The swarm re-plans: taken by an airborne trip only (``HOLDS_IN``); whether it was."""
        if self.state.started and self.state.phase in HOLDS_IN:
            self.state.hold_requested = True
            return True
        return False

    def airspace(self, allowed: bool, overdue: bool, no_way: bool) -> AirspaceVerdict:
        """A drone about to start a span in the shared airspace: what it does now (``AirspaceVerdict``)."""
        if no_way:  # known once the schedule is made: its route has no way through
            return "no way through"
        if allowed:
            return "go"
        if overdue:
            return "overdue"
        if self.state.hold_requested:
            return "hold"
        if self.state.parked_up:
            # Up in the parking layer a drone may be above another one: even at the reserve it
            # waits for its descent's turn (then lands at its own spot); only an operator's stop ends it.
            return "stop" if self.state.stop_reason is not None else "wait"
        return "check reserve"

    def parking(self, parked: bool) -> list[bool]:
        """A held drone's vertical spans once the round's schedule is known: True a climb into the
        parking layer, False a descent from it (its route's first span comes after them)."""
        if self.state.parked_up:  # still up from the last round: its second span is the descent
            return [False]
        return [True, False] if parked else []

    def hold_failsafe(self, battery: int | None, home_m: float) -> bool:
        """While held between rounds: the battery reached the reserve, and the drone must come down.

        Up in the parking layer it cannot come down blindly: the next round's schedule brings it
        down (a Tello's own low-battery landing is the last resort).
        """
        return battery is not None and self.below_reserve(battery, home_m) and not self.state.parked_up
