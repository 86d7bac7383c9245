"""The flight executor: a selected plan -> a route of ``go`` moves -> hover per cell -> land.

The drone takes off at its pad (the base cell's centre unless it has a pad of its own),
descends to the sensing height, visits the plan's cells in its (shortest-tour) order, hovers
each cell's seconds, returns to the pad and lands. Everything it does is reported as it
happens (``on_event``) and summarised in a ``FlightResult``; a drone that refuses or stops
answering ends its flight as ``failed``, never as a hang.

When the swarm re-plans, an airborne flight holds (``request_hold``): it stops at the next
cell boundary and hovers there; ``resume`` then flies the next round's plan from that cell,
without landing, and ``go_home`` ends it when no round follows. Each leg is a result of its own.

Frames: the drone faces the map's +rows direction, so ``go x y z``'s forward axis x is the
map's y (rows) and its left axis y is the map's -x (columns).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from swarmsense.drivers.base import Drone, DroneError, DroneUnresponsive
from swarmsense.drivers.clock import Clock, FixedClock
from swarmsense.drivers.downward import axes
from swarmsense.drivers.frame import Frame
from swarmsense.drivers.mission_pads import MissionPad
from swarmsense.mission.flight.counting import VehicleCounter
from swarmsense.mission.flight.deconflict import CELL_OVERHEAD_S, FIX_CM, LOCALISE_S, PARK_CLIMB_CM, Drift, leg_points
from swarmsense.mission.flight.localise import (
    CORRECTION_SPEED_CM_S,
    REFIX_S,
    Correction,
    Fix,
    correction,
    missing,
    search_window,
)
from swarmsense.mission.flight.localiser import Localiser, PadLocaliser
from swarmsense.mission.flight.safety import Geofence, PreflightFailed, SafetyStop
from swarmsense.mission.flight.trip_rules import FlightState, Pack, StopManner, TripRules, descent_to, go_steps
from swarmsense.mission.model.grid import Grid, pad_cm
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import Plan, home_plan

VERTICAL_SPEED_CM_S = 40
"""Speed of the climb or descent to the sensing height (the ``speed`` setting; ``go`` moves carry their own)."""

EventSink = Callable[[str, dict[str, Any]], None]
FrameSink = Callable[[int, Frame, dict[str, Any]], tuple[str, Awaitable[None]]]
"""Keeps a cell's frame: returns its path relative to the run folder at once, and the work that
writes it (and publishes it), which the flight runs meanwhile: the drone does not wait for it."""
MIN_FRAME_WAIT_S = 0.05
"""Real seconds a missing frame is waited for at least (1.5 frame intervals at 30 fps), past the
hover: a hover cut short by a re-plan still gives the camera a frame's time."""


NO_VIDEO_IN_STATION_MODE = "station mode: a Tello EDU joined to a router sends no video (DJI's Tello FAQ)"
"""Why a drone of ``network = "station"`` has no pictures: its camera is not even asked for."""

AIRSPACE_POLL_S = 0.2
"""Real seconds between two looks at the battery (and a frozen drone's end) while waiting for airspace."""
FIX_TRIES = 3
"""Frames a drone looks at, at one cell, before it counts as lost without a fix (``_localise``): in a
shared airspace its claims count on a fix at every cell. A frame is lost or late now and then
(2.7 % of the looks of a chaos campaign at x50); three in a row say the video or the view is gone."""
POSITION_LOST = "position lost"
"""How the reason of a landing begins when a drone had no fix and may be further off than its
claims allow (``_localise``): where it sits is not known to its claims' width, so it flies no more
in this mission (``MissionMonitor``: taking off again from there, one met another at 20.7 cm)."""
RELOOK_WAIT_S = 0.5
"""Real seconds a look after a failed one waits for a frame at most: at x50 a first look waits only
tenths of a second, less than a busy host's video may lag; a frame that comes ends the wait."""


class AirspaceClaim(Protocol):
    """The flight's side of the shared airspace (``swarm.claims.DroneClaim``): may it start span k?"""

    @property
    def version(self) -> int: ...
    def may_take_off(self) -> tuple[bool, str]: ...
    def may_start(self, span: int) -> tuple[bool, str]: ...
    def scheduled(self) -> bool: ...
    def parked(self) -> bool: ...
    def begin(self, span: int) -> None: ...
    def arrived(self, span: int) -> None: ...
    def landed(self) -> None: ...
    def overdue(self) -> bool: ...
    def lands_in_place(self) -> bool: ...
    async def changed(self, since: int, timeout: float) -> None: ...


@dataclass
class Visit:
    cell: int
    arrive_s: float
    leave_s: float
    battery_at_arrival: int
    battery_at_leave: int
    sensed_s: float
    frame: str | None = None
    """The cell's picture, relative to the run folder (``frames/drone-<id>/run<r>-cell<c>.png``)."""
    frame_missing: str | None = None
    """Why there is no picture ("no frame", "no video: ..."); None with a picture or without capture."""
    frame_delay_s: float | None = None
    """Drone seconds from the moment the drone settled at the cell to the frame's arrival (> 0)."""
    frame_time: float | None = None
    """Wall-clock time (epoch s) the frame arrived: orders the pictures of different drones."""
    sensing_from_s: float | None = None
    """When its hover (the sensing) began: after the localisation, if any (else at ``arrive_s``)."""
    fix: dict[str, Any] | None = None
    """With ``execution.localise``: what the frame before sensing said (``fix``: a ``localise.Fix``),
    the correction flown (``correction_cm``: the ``go``'s forward, left, up; None: none needed) and
    what the cell's own frame said after it (``frame_fix``)."""
    vehicles: int | None = None
    """With ``[map] traffic``: the vehicles counted in the cell's frame (``flight.counting``)."""
    vehicles_missing: str | None = None
    """Why a visit of a map with traffic has no count (no frame, a frame that could not be aligned)."""
    frame_drone_s: float | None = None
    """The drone instant the frame arrived (the fleet's clock, read as the grab ended, less the
    real moment since): the emulator's true count is the one its camera had in view then."""


@dataclass
class FlightResult:
    """One trip. Times are mission (virtual) seconds from the takeoff command."""

    drone: int
    status: str
    battery_start: int
    battery_end: int | None = None
    time_s: float = 0.0
    energy_planned_j: float = 0.0
    energy_unplanned_j: float = 0.0
    """Model energy of what no plan holds but the flight expected: localising and correcting at each
    cell, waiting for the airspace or a late frame, holding while the swarm re-planned."""
    energy_measured_j: float | None = None
    visits: list[Visit] = field(default_factory=list)
    takeoff_to_first_cell_s: float | None = None
    last_cell_to_landed_s: float | None = None
    lost_replies: list[str] = field(default_factory=list)
    error: str | None = None
    started_at: float | None = None
    """Wall-clock time (epoch s) of the takeoff command: orders the trips of different drones."""
    waiting_airspace_s: float = 0.0
    """Drone seconds this leg hovered waiting for the airspace (other drones' spans) to clear."""
    takeoff_wait_s: float = 0.0
    """Drone seconds it waited on the ground for the airspace before taking off (no battery cost)."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class FlightIO:
    """Where a flight's news goes: its events, and (with ``capture_frames``) each sensed cell's frame."""

    on_event: EventSink | None = None
    capture_frames: bool = False
    save_frame: FrameSink | None = None


class Flight:
    """Flies ``plan`` on ``drone``; ``snapshot()`` is what telemetry publishes meanwhile."""

    def __init__(
        self, drone_id: int, drone: Drone, mission: Mission, plan: Plan, time_factor: float = 1.0,
        io: FlightIO | None = None,
    ) -> None:  # fmt: skip
        io = io or FlightIO()
        self.drone_id = drone_id
        self.drone = drone
        self.mission = mission
        self.plan = plan
        self.time_factor = time_factor
        clock = getattr(drone, "clock", None)
        self.clock: Clock = clock if isinstance(clock, Clock) else FixedClock(time_factor)
        """The drone's clock (its driver's: an emulated fleet's shared one, which a stalled host holds)."""
        self.on_event: EventSink = io.on_event or (lambda kind, fields: None)
        self.capture_frames = io.capture_frames
        self.save_frame = io.save_frame
        self.video_error: str | None = None
        """Why the camera could not be started (then every cell's picture is missing, and says so)."""
        self.frames_saved = 0
        self._saving: set[asyncio.Future] = set()
        self.grid = Grid.of(mission.map)
        self.power = mission.power_of(drone_id)
        self.speed_cm_s = max(10, min(100, round(mission.drone.ground_speed_mps * 100)))
        execution = mission.execution
        self.rules = TripRules(
            Pack(mission.drone.battery_energy_j, execution.battery_reserve_percent, execution.energy_drift_percent,
                 self.power.hover_w, self.power.maneuver_w, self.power.ground_speed_mps,
                 execution.move_error_percent / 100.0, execution.hover_drift_cm_s)
        )  # fmt: skip
        """The trip's state and energy book, and every decision on them (pure: ``trip_rules``)."""
        self.cell: int = mission.map.base_cell
        """Where the drone is: the base, or the cell its last complete move reached."""
        self.pad = pad_cm(mission, drone_id)
        """Where it takes off and lands: its own pad, or the base cell's centre (the paper's one pad)."""
        self.position: tuple[float, float] = self.pad
        """Where the drone is (map frame, cm): the pad, or the point its last complete move reached
        (a cell's centre, or the end of a piece of a leg), as planned and claimed."""
        self._flown: tuple[float, float] = self.pad
        """Where the ``go`` steps really took it: whole cm each, so within 0.5 cm per axis of
        ``position`` (each move starts from here, so the roundings never add up)."""
        self.sensed: dict[int, float] = {}
        self._started: float | None = None
        self.geofence = Geofence(mission.map.width_cm, mission.map.height_cm, execution.geofence_margin_cm, self.pad)
        self.reserve_percent = execution.battery_reserve_percent
        self._landing: asyncio.Future | None = None
        self._held_battery: int | None = None
        self._holder: asyncio.Future | None = None
        self._hold_end: FlightResult | None = None
        self._hold_fixing = asyncio.Lock()
        """Held by a hold's fix and correction: ``resume`` ends the hold between two, never within one."""
        self._held_since: float | None = None
        self._reply_lost_counted = drone.reply_lost_s
        """The driver's ``reply_lost_s`` already counted as hovering (``_lost_reply_hover``)."""
        self.known_serials: dict[str, int] = {}
        """Serial numbers seen in other drones' preflight events (serial -> drone)."""
        self.airspace: AirspaceClaim | None = None
        """This leg's claim on the shared airspace (None: the drone has the air to itself)."""
        self._leg_waiting_s = 0.0
        """Drone seconds this leg hovered waiting for the airspace (the leg's ``waiting_airspace_s``)."""
        self.takeoff_wait_s = 0.0
        """Drone seconds it waited on the ground for its takeoff (the schedule's delay, or later)."""
        self.localiser = Localiser(mission) if execution.localise and self.capture_frames else None
        """Registers frames against the map (``execution.localise``, with the camera on)."""
        self.counter: VehicleCounter | None = None
        """Counts the vehicles in each cell's frame (a map with ``traffic``, the camera on)."""
        if mission.map.traffic is not None and self.capture_frames:
            self.counter = VehicleCounter(mission.vehicle_size(), (self.localiser or Localiser(mission)).scene)
        by_pads = execution.localise and self._network() == "station" and bool(mission.map.pads)
        self.pad_localiser = PadLocaliser(mission) if by_pads else None
        """Without video (station mode): the mission pads fix the drone, where it sees one."""
        self._looked_at_s: float | None = None
        """Mission seconds of the last look for a fix (a wait for the airspace looks again ``REFIX_S`` later)."""
        self.refixes = 0
        """Fixes taken while waiting for the airspace: ``_keep_position``."""
        self.landing_pad: MissionPad | None = None
        """The mission pad on the station this sortie lands on (``between``), or None."""
        self.landing_station: int | None = None
        """The station a sortie lands on (``between``), or None."""
        self.slot: int | None = None
        """A mission over slots: the slot this flight is the sortie of (its telemetry's map is that slot's)."""

    # ------------------------------------------------------------------ the trip's state (``rules``)
    @property
    def state(self) -> FlightState:
        return self.rules.state.phase

    @state.setter
    def state(self, phase: FlightState) -> None:
        self.rules.state.phase = phase

    @property
    def stop_reason(self) -> str | None:
        """Set by ``land_now``: "land-all" or "emergency" (an operator's stop)."""
        return self.rules.state.stop_reason

    @property
    def parked_up(self) -> bool:
        """Up in the parking layer, holding: the next round's spans start up there."""
        return self.rules.state.parked_up

    @property
    def energy_planned_j(self) -> float:
        return self.rules.energy_planned_j

    @energy_planned_j.setter
    def energy_planned_j(self, joules: float) -> None:
        self.rules.energy_planned_j = joules

    @property
    def battery_start(self) -> int | None:
        return self.rules.battery_start

    @battery_start.setter
    def battery_start(self, percent: int | None) -> None:
        self.rules.battery_start = percent

    @property
    def fixes(self) -> bool:
        """Whether this flight fixes its position at cells: by its frames (it localises, and its
        network has video) or by the mission pads in sight (station mode)."""
        by_frames = self.localiser is not None and self._network() == "ap" and self.video_error is None
        return by_frames or self.pad_localiser is not None

    def claim_terms(self) -> tuple[float, Drift]:
        """What its airspace claims count per cell beyond the hover, and how its uncertainty grows."""
        execution = self.mission.execution
        fix_at = None
        if self.pad_localiser is not None:  # only where a pad is in sight
            fix_at = self.pad_localiser.cells_with_pads([self.grid.centre_cm(c) for c in range(self.grid.cells)])
        drift = Drift(execution.move_error_percent / 100.0, execution.hover_drift_cm_s, self.fixes,
                      self.rules.uncertainty_cm if self.holding else 0.0, fix_at,
                      FIX_CM + execution.localise_tolerance_cm)  # fmt: skip
        return CELL_OVERHEAD_S + (LOCALISE_S if self.fixes else 0.0), drift

    def _home_m(self) -> float:
        return math.dist(self.position, self.pad) / 100.0

    def between(
        self, takeoff: tuple[float, float], landing: tuple[float, float], pad: int | None = None,
        station: int | None = None,
    ) -> None:  # fmt: skip
        """A sortie of a mission over slots, on the ground at ``takeoff`` (its pad, or the station it
        charged on) and landing at ``landing``: its way "home" (the battery reserve's, the trip's
        end) now leads there, and with ``pad`` (a mission pad on the station) it centres on the pad
        before it lands. The geofence keeps the drone's own pad (stations lie inside it). Its landing
        event there names ``station``: every agent then knows who stands on which station."""
        self.position = self._flown = takeoff
        self.pad = landing
        self.landing_pad = None if pad is None else MissionPad(pad, *landing)
        self.landing_station = station

    @property
    def took_off_at(self) -> float | None:
        """Drone time of the takeoff command (None before it): a sortie's place on the mission clock."""
        return self._started

    # ------------------------------------------------------------------ clock
    def mission_s(self) -> float:
        """Virtual seconds since the takeoff command (0 before it)."""
        return 0.0 if self._started is None else self.clock.now() - self._started

    def snapshot(self) -> dict[str, Any]:
        state = self.drone.latest()
        battery = state.battery if state is not None else None
        measured = None
        if battery is not None and self.battery_start is not None:
            measured = self._measured_j(self.battery_start, battery)
        return {
            "state": self.state,
            "battery": battery,
            "height_cm": state.height_cm if state is not None else None,
            "cell": self.cell,
            "sensed_s": {str(c): s for c, s in self.sensed.items()},
            "energy_planned_j": self.energy_planned_j,
            "energy_measured_j": measured,
            "time_s": self.mission_s(),
            # The time factor asked and, under a fleet clock, the one the machine keeps (watchers show it).
            "time_factor": [self.clock.factor, self.clock.achieved()],
            "state_age_s": None if state is None else round(state.age(), 3),
            "frame_age_s": self._frame_age(),
            "frames": self.frames_saved,
            "plan_s": self.plan.hover_s,
            "map": self.mission.map_summary(self.slot),
            # Where the drone was commanded to be (dead reckoning, map frame), and where it goes.
            # A Tello here never turns: it faces +rows (heading 0) from takeoff to landing.
            "position_cm": [round(self.position[0], 1), round(self.position[1], 1)],
            "heading_deg": 0.0,
            "pad_cm": [round(self.pad[0], 1), round(self.pad[1], 1)],
            "route": list(self.plan.route),
        }

    def _frame_age(self) -> float | None:
        """Real seconds since the newest video frame arrived (None without video): the link's health."""
        video = self.drone.video() if self.capture_frames else None
        age = None if video is None else video.get("age_s")
        return None if age is None else round(age, 3)

    def _measured_j(self, battery_start: int, battery_end: int) -> float:
        return self.rules.measured_j(battery_start, battery_end)

    def _event(self, kind: str, **fields: Any) -> None:
        self.on_event(kind, {"time_s": self.mission_s(), **fields})

    # ------------------------------------------------------------------ flying
    async def _leg(self, span: int, target: tuple[float, float], check_reserve: bool = True) -> int | None:
        """Fly to ``target``; in a shared airspace piece by piece (``leg_points``), each piece once its
        span is clear. Returns the span after the leg, or None: the swarm asked for a hold while a
        piece waited, and the drone holds where it is (a clear piece is flown, hold or not).
        """
        claim = self.airspace
        if claim is None:
            await self._fly_to(target, check_reserve)
            return span + 1
        for point in leg_points(self.position, target):
            if not await self._clear(span):
                return None
            claim.begin(span)
            await self._fly_to(point, check_reserve)
            claim.arrived(span)
            span += 1
        return span

    async def _go_home(self) -> None:
        """Fly back to the drone's pad (the base cell's centre unless it has a pad of its own).

        No battery-reserve check on the way: going home is what the reserve asks for.
        """
        await self._fly_to(self.pad, check_reserve=False)

    async def _fly_to(self, target: tuple[float, float], check_reserve: bool = True) -> None:
        """A straight line from where the drone is to ``target`` (map frame, cm), in ``go`` steps.

        The battery reserve (and a land-all) is checked before every step, not only at cells: a
        leg split into several ``go``s lasts up to ~30 s, long enough for a draining battery to
        pass from above the reserve to empty. Position and planned energy follow each step, so a
        stop mid-leg flies home from where the drone really is.
        """
        planned = math.dist(self.position, target)
        leg_j = self.power.maneuver_w * planned / 100.0 / self.power.ground_speed_mps
        counted = self.energy_planned_j + leg_j  # the leg's exact planned energy, once it is flown
        # The steps go from where the drone really is: from the planned point instead, each leg's
        # rounding to whole cm would add to the last one's, and after a trip of short pieces the
        # drone would be centimetres from where its claims say (that much of the clearance gone).
        for step in go_steps(self._flown, target, self.speed_cm_s):
            if check_reserve:
                self._check_reserve()
            self.geofence.check(*step.end)
            await self.drone.move(step.forward, step.left, 0, self.speed_cm_s)
            self.position = self._flown = step.end
            self.energy_planned_j += self.rules.leg_j(step.metres)
            self.rules.moved(step.metres * 100.0)
        self.position = target
        self.energy_planned_j = counted

    async def _clear(self, span: int) -> bool:
        """Hover until the shared airspace lets this drone start span ``span`` (at once without one).

        Returns False if the swarm asked for a hold meanwhile (the drone holds where it is). The
        wait hovers in no plan: its seconds count in ``waiting_airspace_s`` and its energy as
        expected (like a hold), so that energy drift does not fire on it; the battery reserve
        and a land-all still end it. A round whose members' spans never all came ends it too:
        ``SafetyStop`` (the drone lands where it is).
        """
        claim = self.airspace
        if claim is None:
            return True
        began: float | None = None
        try:
            while True:
                version = claim.version
                allowed, waiting_for = claim.may_start(span)
                no_way = claim.lands_in_place()
                verdict = self.rules.airspace(allowed, not no_way and not allowed and claim.overdue(), no_way)
                if verdict == "no way through":
                    raise SafetyStop("airspace: no way through for its route")
                if verdict == "go":
                    return True
                if verdict == "overdue":
                    raise SafetyStop(f"airspace: no word from {waiting_for}")
                if verdict == "hold":
                    return False
                if verdict == "stop":
                    raise SafetyStop(str(self.stop_reason))
                if verdict == "check reserve":
                    self._check_reserve()
                if began is None:
                    began = self.mission_s()
                    self.state = "waiting-airspace"
                    self._event("waiting-airspace", span=span, waiting_for=waiting_for)
                await claim.changed(version, AIRSPACE_POLL_S)
                await self._keep_position()
        finally:
            if began is not None:
                waited = self.mission_s() - began
                self._leg_waiting_s += waited
                self.rules.hovered(waited, planned=False)
                self.state = "flying"
                self._event("airspace-clear", span=span, waited_s=waited)

    async def _park_if_told(self) -> int | None:
        """A held drone's start in a shared airspace: its first route span, after any parking.

        It waits (hovering where it is, its own spot) for the round's schedule. If the schedule
        parks it (each held drone's way passed where another hovered), it climbs out of the way
        at once, waits up there, and comes down when the others are clear: its route then starts
        at span 3. None: the swarm asked for a hold before it came down (it holds up there, and
        comes down first when it resumes). A drone still up from such a hold comes down here
        first: its spot is its own from the round's start.
        """
        claim = self.airspace
        assert claim is not None
        while not claim.scheduled():
            version = claim.version
            if claim.overdue():
                raise SafetyStop("airspace: no schedule (the spans of the round did not all come)")
            if not self.parked_up:  # (up there it must not come down blindly, even at the reserve)
                self._check_reserve()
            await claim.changed(version, AIRSPACE_POLL_S)
        if claim.lands_in_place():
            raise SafetyStop("airspace: no way through for its route")
        span = 1
        for climb in self.rules.parking(not self.parked_up and claim.parked()):
            if not await self._vertical_span(span, climb):
                return None
            span += 1
        return span

    async def _vertical_span(self, span: int, climb: bool) -> bool:
        """A parked drone's climb into the parking layer, or its descent from it, once the span is
        clear (False: a hold came first, and it holds where it is, up or down)."""
        claim = self.airspace
        assert claim is not None
        if not await self._clear(span):
            return False
        claim.begin(span)
        if climb:
            self._event("parking", cell=self.cell, climb_cm=PARK_CLIMB_CM)
            await self.drone.up(PARK_CLIMB_CM, VERTICAL_SPEED_CM_S)
        else:
            await self.drone.down(PARK_CLIMB_CM, VERTICAL_SPEED_CM_S)
        self.rules.state.parked_up = climb
        claim.arrived(span)
        return True

    async def _land_here(self) -> None:
        """Land where the drone is: in a shared airspace the way home is another drone's, not this one's."""
        await self.drone.land()
        if self.airspace is not None:
            self.airspace.landed()

    async def preflight(self) -> dict[str, Any]:
        """The checks before takeoff, each by name; raises ``PreflightFailed`` at the first that fails."""
        state = self.drone.latest()
        if state is None:
            raise PreflightFailed("state", f"no state packet in the last {self.drone.stale_after_s:g} s")
        sdk = await self.drone.query("sdk?")
        if not sdk.isdigit() or int(sdk) < 30:
            raise PreflightFailed("sdk", f"SDK {sdk!r}: 3.0 or later is needed (per-drone ports)")
        serial = await self.drone.query("sn?")
        entry = self.mission.fleet.find(self.drone_id)
        recorded = None if entry is None else entry.serial
        if recorded is not None and serial != recorded:
            raise PreflightFailed("serial", f"the drone at this address is {serial}, the mission says {recorded}")
        if serial in self.known_serials and self.known_serials[serial] != self.drone_id:
            raise PreflightFailed("serial", f"{serial} is also drone {self.known_serials[serial]}'s serial number")
        capacity = self.mission.drone.battery_energy_j
        available = state.battery / 100 * capacity
        needed = self.plan.energy_j + self.reserve_percent / 100 * capacity
        if available < needed:
            raise PreflightFailed(
                "battery",
                f"{state.battery} % = {available:.0f} J < plan {self.plan.energy_j:.0f} J + reserve "
                f"{self.reserve_percent:g} % ({needed:.0f} J)",
            )
        return {"sdk": sdk, "serial": serial, "battery": state.battery}

    def land_now(self, reason: str, emergency: bool = False) -> None:
        """Stop the trip at once (operator's land-all, or emergency); the flight coroutine ends it."""
        if self.rules.land_now(reason, emergency):
            if not self.rules.state.returning:
                self._end_hold_now()
            command = self.drone.emergency() if emergency else self.drone.land_now()
            self._landing = asyncio.ensure_future(command)
            # A held drone has no trip running: its agent ends the flight with ``go_home``, which
            # sees ``stop_reason`` and only waits for the touchdown.

    # ------------------------------------------------------------------ holding in the air
    @property
    def holding(self) -> bool:
        """Held since its last leg and not yet resumed (it may have landed meanwhile: ``resume`` says so)."""
        return self.rules.state.held

    def request_hold(self) -> None:
        """The swarm re-plans: stop at the next cell boundary (or cut the hover short) and hover there.

        Only an airborne drone holds (``HOLDS_IN``); one still on the ground re-plans without taking
        off. A drone waiting for the airspace ends its wait where it hovers and holds there.
        """
        self.rules.request_hold()

    async def _hold_position(self) -> None:
        """Hover in place, with keepalives, until the next plan (or ``go_home``) takes over; with a
        fix every ``REFIX_S`` drone seconds, as a wait for the airspace (a hold's wander must not
        add up: held 40 s, a drone drifted 21.6 cm, and its next spans started from there).

        The safety rules do not wait for the next plan: at the battery reserve the drone flies
        home and lands; a drone that stops answering is a failure (landing attempted). Either
        way the leg's result waits in ``_hold_end`` for ``resume``.
        """
        trouble = "battery reserve"
        try:
            while True:
                await self.drone.hover(2.0)
                state = self.drone.latest()
                if self.rules.hold_failsafe(state.battery if state is not None else None, self._home_m()):
                    break
                async with self._hold_fixing:  # (``resume`` waits for a correction under way)
                    await self._keep_position()
        except DroneError as exc:
            trouble = str(exc)  # the leg below fails at once and says why
        self.rules.state.returning = True
        self._account_hold()
        self.plan = home_plan(self.mission, self.cell, self.drone_id)
        if self.airspace is not None:
            self._hold_end = await self._come_down_here(trouble)
        else:
            self._hold_end = await self._trip(takeoff=False)

    async def _come_down_here(self, trouble: str) -> FlightResult:
        """The held drone's failsafe in a shared airspace: land where it hovers (no flight home).

        The way home is in nobody's schedule: other drones may be on it. At the battery reserve
        this is a stop; a drone that stopped answering is a failure (a landing is asked once).
        """
        held = self._held_battery if self._held_battery is not None else -1
        result = FlightResult(self.drone_id, "failed", battery_start=held, started_at=time.time())
        began = self.mission_s()
        if trouble == "battery reserve":
            await self._stop(result, trouble, began)
        else:
            result.error, self.state = trouble, "failed"
            self._event("failure", reason=trouble)
            await self._safe_landing()
            result.time_s = self.mission_s() - began
        await self._stop_camera()
        return result

    def _end_hold_now(self) -> None:
        if self._holder is not None:
            self._holder.cancel()
            self._holder = None

    def _account_hold(self) -> None:
        if self._held_since is not None:
            self.rules.hovered(self.mission_s() - self._held_since, planned=False)
            self._held_since = None

    async def resume(self, plan: Plan) -> FlightResult:
        """Continue a held flight with a new plan, from where the drone hovers, without landing.

        A plan without cells (the "fly home" plan) returns to the base and lands. If the drone
        had to come down while it held (battery reserve, no answer), that leg is the result,
        and its final event is published again for the round that asked.
        """
        if not self.rules.state.held:
            raise RuntimeError(f"drone {self.drone_id} is not holding in the air")
        self.rules.state.held = False
        if self.rules.state.returning and self._holder is not None:
            await self._holder  # the failsafe is flying it home: let it finish
        async with self._hold_fixing:  # a correction is one motion: never cut, never sent twice
            self._end_hold_now()
        if self._hold_end is not None:
            ended, self._hold_end, self.rules.state.returning = self._hold_end, None, False
            if ended.status == "failed":
                self._event("failure", reason=ended.error or "failed while holding")
            else:
                self._event("landed", reason=ended.error, battery=ended.battery_end)
            return ended
        self._account_hold()
        self.plan = plan
        return await self._trip(takeoff=False)

    async def go_home(self) -> FlightResult:
        """A held flight that gets no new plan (the mission ended or re-planning failed): home and land."""
        return await self.resume(home_plan(self.mission, self.cell, self.drone_id))

    # ------------------------------------------------------------------ the camera
    async def _start_camera(self) -> None:
        """Before takeoff: the downward camera and its stream. A failure costs the pictures, not the trip."""
        if not self.capture_frames:
            return
        if self._network() == "station":
            self.video_error = NO_VIDEO_IN_STATION_MODE
            self._event("video-failed", reason=self.video_error)
            return
        try:
            await self.drone.start_video(downward=True)
        except DroneError as exc:
            self.video_error = str(exc)
            self._event("video-failed", reason=str(exc))

    def _network(self) -> str:
        entry = self.mission.fleet.find(self.drone_id)
        return "ap" if entry is None else entry.network

    async def _stop_camera(self) -> None:
        if self.capture_frames:
            with contextlib.suppress(DroneError):
                await self.drone.stop_video()

    def _grab(self, settled: float, hover_s: float) -> asyncio.Future[Frame | None] | None:
        """Start waiting for the cell's frame: the first to arrive after ``settled``, during the hover."""
        if self.video_error is not None:
            return None
        wait = hover_s / self.time_factor + self._frame_wait()
        return asyncio.ensure_future(self.drone.frame_after(settled, wait))

    def _arrived(self, grab: asyncio.Future[Frame | None], into: list[float]) -> None:
        """The drone instant the grabbed frame's last datagram came, into ``into``: the clock now,
        less the few real milliseconds since at the factor (the loop may run the callback late;
        a frame 33 ms late is the next one's, and the true count looked up would be the next's)."""
        if grab.cancelled() or grab.exception() is not None or (frame := grab.result()) is None:
            return
        into.append(self.clock.now() - (time.monotonic() - frame.arrived) * self.time_factor)

    def _frame_wait(self) -> float:
        return max(self.mission.execution.frame_wait_s / self.time_factor, MIN_FRAME_WAIT_S)

    async def _keep_frame(
        self, visit: Visit, grab: asyncio.Future[Frame | None] | None, settled: float, grabbed_at: list[float]
    ) -> None:
        """Take the grabbed frame (waiting at most ``frame_wait_s`` past the hover) into the visit.

        A wait past the hover is hovering in no plan: it counts as expected energy, like a hold.
        """
        if grab is None:
            visit.frame_missing = f"no video: {self.video_error}"
            visit.vehicles_missing = visit.frame_missing if self.counter is not None else None
            return
        waited_from = self.mission_s()
        try:  # the wait past the hover is this bound, also after a hover cut short by a re-plan
            frame = await asyncio.wait_for(grab, self._frame_wait())
        except (TimeoutError, DroneError):
            frame = None
        self.rules.hovered(max(0.0, self.mission_s() - waited_from), planned=False)
        if frame is None:  # (the driver never returns a frame that arrived before the drone settled)
            video = self.drone.video()
            never = video is not None and video.get("frames") == 0
            # A Tello EDU in station mode sends no video at all (DJI's FAQ): say so rather than "lost".
            visit.frame_missing = "no frame (no video has arrived since streamon)" if never else "no frame"
            visit.vehicles_missing = visit.frame_missing if self.counter is not None else None
            return
        visit.frame_delay_s = (frame.arrived - settled) * self.time_factor
        visit.frame_time = time.time() - (time.monotonic() - frame.arrived)
        after: Fix | None = None
        if self.localiser is not None and visit.fix is not None:  # where the cell's own picture was taken
            after = await self.localiser.frame(frame, self._flown, search_window(self.rules.uncertainty_cm))
            visit.fix["frame_fix"] = after.to_json()
            if after.position is not None and after.registered:
                self._flown = after.position
        counting = None
        if self.counter is not None:  # (off the trip: the drone flies on while its frame is counted)
            visit.frame_drone_s = round(grabbed_at[0], 4) if grabbed_at else None
            counting = asyncio.ensure_future(self._count(visit, frame, self._flown, after))
            self._saving.add(counting)
            counting.add_done_callback(self._saving.discard)
        if self.save_frame is not None:
            extra: dict[str, Any] = {}  # (filled in by the count before the frame goes on the mesh)
            visit.frame, work = self.save_frame(visit.cell, frame, extra)
            saving = asyncio.ensure_future(self._save(visit, self._counted_first(counting, visit, extra, work)))
            self._saving.add(saving)
            saving.add_done_callback(self._saving.discard)
            self.frames_saved += 1

    async def _count(self, visit: Visit, frame: Frame, belief: tuple[float, float], first: Fix | None) -> None:
        """Count the vehicles in the cell's frame into ``visit`` (a failure costs the count, never the flight)."""
        assert self.counter is not None
        height = self.localiser.height_cm if self.localiser is not None else self.mission.map.sensing_height_cm
        try:
            count = await self.counter.count(frame.image, belief, height, first)
        except Exception as exc:
            visit.vehicles, visit.vehicles_missing = None, f"not counted: {exc}"
            return
        visit.vehicles, visit.vehicles_missing = count.vehicles, count.reason

    @staticmethod
    async def _counted_first(
        counting: asyncio.Future[None] | None, visit: Visit, extra: dict[str, Any], work: Awaitable[None]
    ) -> None:
        """The frame's saving, after its count (which goes on the mesh with it)."""
        if counting is not None:
            await asyncio.shield(counting)
            extra["vehicles"] = visit.vehicles
        await work

    @staticmethod
    async def _save(visit: Visit, work: Awaitable[None]) -> None:
        try:
            await work
        except Exception as exc:  # a full disk costs the picture, never the flight
            visit.frame, visit.frame_missing = None, f"not saved: {exc}"

    async def _saved(self) -> None:
        """Wait for the pictures still being written (the trip's record must name only files that exist)."""
        if self._saving:
            await asyncio.gather(*self._saving)

    # ------------------------------------------------------------------ where the drone really is
    async def _localise(self, cell: int) -> dict[str, Any] | None:
        """Before sensing ``cell``: register a frame (or read the pad in sight), take it as the
        position, and fly back to the cell's centre if off by more than the tolerance
        (``flight.localise``). None without it. The wait and the correction are in no plan: their
        energy counts as expected (like a hold). No fix leaves the flight on dead reckoning; but
        where its claims count on one (``_claims_count_on_fixes``), it looks ``FIX_TRIES`` times,
        and a drone then further off than its claims allow stops and lands where it is: flying on,
        it would be where nobody's schedule keeps the others away (``SafetyStop``)."""
        execution = self.mission.execution
        counted_on = self._claims_count_on_fixes()
        settle_s = execution.frame_settle_s + execution.video_latency_s
        record = None
        for look in range(FIX_TRIES if counted_on else 1):
            record = await self._fix(self.grid.centre_cm(cell), settle_s if look == 0 else 0.0, relook=look)
            if record is None:
                return None
            self._event("localised", cell=cell, **record)
            if record["fix"]["registered"]:
                return record
        fix_cm = FIX_CM + execution.localise_tolerance_cm
        if counted_on and self.rules.lost(fix_cm, execution.clearance_margin_cm):
            raise SafetyStop(
                f"{POSITION_LOST}: no fix at cell {cell} in {FIX_TRIES} looks, {self.rules.uncertainty_cm:.0f} cm "
                f"uncertain where its claims allow {fix_cm + execution.clearance_margin_cm:.0f}"
            )
        return record

    def _claims_count_on_fixes(self) -> bool:
        """Whether this trip's airspace claims were made for a fix at every cell (``claim_terms``):
        a shared airspace, and fixes by frames (by pads, the claims count on them where a pad is)."""
        return self.airspace is not None and self.fixes and self.pad_localiser is None

    async def _keep_position(self) -> None:
        """Waiting for the airspace (a wait no schedule foresaw, of any length): a new fix every
        ``REFIX_S`` drone seconds, and back to where the drone should be if it drifted off (a drone
        that waited 2 minutes unfixed drifted 70 cm, its next fix out of reach). Its time is the
        wait's. (Not while sensing: a correction near a hover's end would lengthen it; the
        clearances count a whole stay's wander.)"""
        looked = self._looked_at_s
        if not self.fixes or looked is None or self.mission_s() - looked < REFIX_S:
            return
        if self.rules.state.hold_requested or self.stop_reason is not None:
            return  # (the hold or the stop comes first)
        record = await self._fix(self.position, 0.0, account=False)
        if record is not None:
            self.refixes += 1
            self._event("localised", cell=self.cell, hold=True, **record)

    async def _fix(
        self, target: tuple[float, float], settle_s: float, account: bool = True, relook: int = 0
    ) -> dict[str, Any] | None:
        """A fix after ``settle_s`` drone seconds, and the correction to ``target``: the record (look
        number ``relook`` after failed ones waits up to ``RELOOK_WAIT_S`` for its frame, and looks
        wider: ``search_window``)."""
        if self.pad_localiser is not None:
            return await self._fix_by_pad(target, settle_s, account)
        if self.localiser is None:
            return None
        if self.video_error is not None:
            return {"fix": missing(f"no video: {self.video_error}").to_json(), "correction_cm": None}
        began = self._looked_at_s = self.mission_s()
        wait = settle_s / self.time_factor
        patience = max(RELOOK_WAIT_S, self._frame_wait()) if relook else self._frame_wait()
        fix = await self.localiser.look(
            self.drone, self._flown, time.monotonic() + wait, wait + patience, again_s=self._frame_wait(),
            search_cm=search_window(self.rules.uncertainty_cm, relook),
        )  # fmt: skip
        record: dict[str, Any] = {"fix": fix.to_json(), "correction_cm": None}
        move = correction(fix, target, self.mission.execution.localise_tolerance_cm)
        if fix.position is not None and fix.registered:
            self._flown = fix.position
            if move.moves:
                record["correction_cm"] = [move.forward, move.left, move.up]
                await self._correct(fix, move)
        self._account_fix(fix.registered, began, account)
        return record

    async def _fix_by_pad(self, target: tuple[float, float], settle_s: float, account: bool) -> dict[str, Any]:
        """Station mode: the pad in sight gives the fix, and ``go ... m<id>`` the correction."""
        assert self.pad_localiser is not None
        began = self._looked_at_s = self.mission_s()
        settled = time.monotonic() + settle_s / self.time_factor
        fix, pad = await self.pad_localiser.look(self.drone, self._flown, settled)
        record: dict[str, Any] = {"fix": fix.to_json(), "correction_cm": None}
        if fix.position is not None and pad is not None:
            self._flown = fix.position
            if math.dist(fix.position, target) > self.mission.execution.localise_tolerance_cm:
                self.geofence.check(*target)
                flown_to = await self.pad_localiser.correct(self.drone, pad, target)
                if flown_to is not None:
                    record["correction_cm"] = flown_to
                    self._flown = target
        self._account_fix(fix.registered, began, account)
        return record

    def _account_fix(self, registered: bool, began: float, account: bool) -> None:
        """A fix's seconds as expected energy (``account``: not already a hover's or a wait's), and
        the uncertainty it leaves."""
        seconds = self.mission_s() - began if account else 0.0
        if registered:
            self.rules.corrected(seconds, FIX_CM + self.mission.execution.localise_tolerance_cm)
        else:
            self.rules.hovered(seconds, planned=False)

    async def _correct(self, fix: Fix, move: Correction) -> None:
        """Fly ``move`` (a ``go``, and the bump's way back down): the drone is then where it was sent."""
        assert fix.position is not None and fix.yaw_deg is not None
        forward_axis, right_axis = axes(fix.yaw_deg)
        end = (fix.position[0] + move.forward * forward_axis[0] - move.left * right_axis[0],
               fix.position[1] + move.forward * forward_axis[1] - move.left * right_axis[1])  # fmt: skip
        self.geofence.check(*end)
        await self.drone.move(move.forward, move.left, move.up, CORRECTION_SPEED_CM_S)
        if move.up:
            await self.drone.down(move.up, VERTICAL_SPEED_CM_S)
        self._flown = end

    # ------------------------------------------------------------------ the trip
    async def _hover(self, seconds: float) -> float:
        """Hover in short pieces, checking the battery reserve and a hold request between them.

        Returns the (virtual) seconds hovered: less than asked if the swarm re-plans meanwhile.
        """
        # The pieces count down to one end time, so the wake-ups' lateness does not add up.
        end = self.clock.now() + seconds
        while (remaining := end - self.clock.now()) > 0 and not self.rules.state.hold_requested:
            await self.drone.hover(min(remaining, 2.0))
            self._check_reserve()
        return seconds - max(0.0, remaining)

    def _check_drift(self, battery: int) -> None:
        """Once per trip: measured energy well above the plan so far is worth a re-plan (an event)."""
        if self.rules.drifted(battery, self.mission_s(), len(self.sensed)):
            assert self.battery_start is not None
            measured = self._measured_j(self.battery_start, battery)
            self._event("energy-drift", energy_measured_j=measured, energy_planned_j=self.energy_planned_j)

    def _check_affordable(self, battery: int | None) -> None:
        """In the air, before a new plan: a battery that no longer covers it and the reserve flies home
        instead of starting cells it cannot finish."""
        if battery is not None and self.plan.route and not self.rules.affordable(self.plan.energy_j, battery):
            raise SafetyStop("battery reserve")

    def _check_reserve(self) -> None:
        state = self.drone.latest()
        reason = self.rules.stop_reason_now(state.battery if state is not None else None, self._home_m())
        if reason is not None:
            raise SafetyStop(reason)

    async def fly(self) -> FlightResult:
        """Fly the plan once. Never raises for drone trouble: a failure is in the result.

        The result's status is "landed", "stopped" (land-all, battery reserve), "failed", or
        "holding": the swarm re-plans and the drone hovers at its cell for ``resume``.
        """
        return await self._trip(takeoff=True)

    async def _take_off(self, result: FlightResult) -> None:
        checks = await self.preflight()
        self._event("preflight", **checks)
        self.battery_start = await self.drone.battery()
        result.battery_start = self.battery_start
        await self._start_camera()
        if self.localiser is not None and self.video_error is None:
            await self.localiser.prepare()
        if self.counter is not None and self.video_error is None:
            await self.counter.scene()  # (the map's picture before the takeoff, as the localiser's)
        if self.pad_localiser is not None:
            await self.drone.mission_pads(True)
        if self.airspace is not None and self.localiser is not None and self._network() == "ap" and self.video_error:
            # Its claims counted on a fix at every cell: blind, it would need wider ones than it holds.
            raise PreflightFailed("video", f"no video to localise by in a shared airspace ({self.video_error})")
        self.state = "flying"
        self._started = self.clock.now()
        self.rules.state.started = True
        result.started_at = time.time()
        self._event("takeoff", battery=self.battery_start)
        if self.airspace is not None:
            self.airspace.begin(0)
        await self.drone.takeoff()
        height = await self.drone.height_cm()
        descend = descent_to(height, self.mission.map.sensing_height_cm)
        if descend > 0:
            await self.drone.down(descend, VERTICAL_SPEED_CM_S)
        elif descend < 0:
            await self.drone.up(-descend, VERTICAL_SPEED_CM_S)
        if self.airspace is not None:
            self.airspace.arrived(0)

    async def _trip(self, takeoff: bool) -> FlightResult:
        """One leg: take off (or continue from the hold), visit the plan's cells, fly home and land;
        or end in a hold, a stop or a failure. Never raises for drone trouble."""
        result = FlightResult(self.drone_id, "failed", battery_start=-1)
        energy_before, unplanned_before = self.energy_planned_j, self.rules.holding_j
        leg_began = self.mission_s()
        try:
            if self.stop_reason is not None:
                raise SafetyStop(self.stop_reason)
            if takeoff:
                await self._take_off(result)
            else:
                await self._continue(result)
            first: int | None = 1
            if self.airspace is not None and not takeoff:
                first = await self._park_if_told()
            span = None if first is None else await self._visit_cells(result, first, takeoff)
            # (A leg that did not end is a hold: its wait saw the request.)
            if span is None or self.rules.state.hold_requested or not await self._land_home(result, span, leg_began):
                await self._hold(result, leg_began)
        except SafetyStop as exc:
            await self._stop(result, str(exc), leg_began)
        except DroneError as exc:
            if self.stop_reason is not None:  # a land-all abandoned the command in flight
                await self._stop(result, self.stop_reason, leg_began)
            else:
                await self._fail(result, exc, leg_began)
        finally:
            result.waiting_airspace_s, self._leg_waiting_s = self._leg_waiting_s, 0.0
            if takeoff:
                result.takeoff_wait_s = self.takeoff_wait_s
            result.energy_planned_j = self.energy_planned_j - energy_before
            self._lost_reply_hover()
            result.energy_unplanned_j = self.rules.holding_j - unplanned_before
            result.lost_replies = list(self.drone.lost_replies)
            if result.status != "holding":
                await self._stop_camera()  # landed, stopped or failed: the stream is of no more use
            await self._saved()
        return result

    def _lost_reply_hover(self) -> None:
        """The drone seconds the driver waited out lost replies since the last count: hovering in no
        plan. Uncounted, one lost reply's 13.5 s wait put a demo drone's measured energy 26 % over
        what its flight expected (the emulator loses 0.3 % of replies, as a Tello's link does)."""
        lost = self.drone.reply_lost_s
        if lost > self._reply_lost_counted:
            self.rules.hovered(lost - self._reply_lost_counted, planned=False)
        self._reply_lost_counted = lost

    async def _continue(self, result: FlightResult) -> None:
        """A held drone's next leg begins where it hovers, with the battery it had at the hold."""
        # The battery at the hold: the hovering while the swarm re-planned belongs to this leg.
        result.battery_start = self._held_battery if self._held_battery is not None else await self.drone.battery()
        result.started_at = time.time()
        self.state = "flying"
        now = self.drone.latest()
        battery = now.battery if now is not None else None
        self._event("continued", cell=self.cell, route=list(self.plan.route), battery=battery)
        if self.airspace is not None:  # its first span is where it hovers
            self.airspace.begin(0)
            self.airspace.arrived(0)
        if not self.parked_up:  # (up in the parking layer: checked once it is down)
            self._check_reserve()  # it may have reached the reserve while it held
            self._check_affordable(battery)

    async def _visit_cells(self, result: FlightResult, span: int, takeoff: bool) -> int | None:
        """Fly to each cell of the plan and sense it; the span after the last one, or None when a
        hold came while a piece of a leg waited for the airspace (the drone holds where it is)."""
        for cell in self.plan.route:
            self._check_reserve()
            if self.rules.state.hold_requested:
                break
            after = await self._leg(span, self.grid.centre_cm(cell))
            if after is None:
                return None
            span = after
            self.cell = cell
            arrive = self.mission_s()
            if result.takeoff_to_first_cell_s is None and takeoff:
                result.takeoff_to_first_cell_s = arrive
            result.visits.append(await self._sense(cell, arrive))
        return span

    async def _sense(self, cell: int, arrive: float) -> Visit:
        """Hover the cell's seconds (fewer if the swarm re-plans) while its frame is grabbed."""
        battery_in = await self.drone.battery()
        self._event("cell-reached", cell=cell, battery=battery_in)
        fix = await self._localise(cell)
        self.state = "sensing"
        hover = float(self.plan.hover[cell])
        began, began_drone, sensing_from = time.monotonic(), self.clock.now(), self.mission_s()
        # Settled once the move's reply is in and the settle time passed; the cell's frame is the
        # first one to arrive a video latency after that (a frame shows where the drone was that
        # long before it arrives), grabbed while the drone hovers (not after it).
        execution = self.mission.execution
        settled = began + (execution.frame_settle_s + execution.video_latency_s) / self.time_factor
        grab = self._grab(settled, hover) if self.capture_frames else None
        grabbed_at: list[float] = []  # (the drone instant the frame came: a held clock holds it too)
        if grab is not None:
            grab.add_done_callback(lambda done: self._arrived(done, grabbed_at))
        try:
            hovered = await self._hover(hover)
        except BaseException:
            if grab is not None:
                grab.cancel()
            raise
        sensed = self.clock.now() - began_drone
        self.sensed[cell] = self.sensed.get(cell, 0.0) + sensed
        self.rules.hovered(hovered, planned=True)
        visit = Visit(cell, arrive, 0.0, battery_in, 0, sensed, sensing_from_s=sensing_from, fix=fix)
        if self.capture_frames:
            await self._keep_frame(visit, grab, settled, grabbed_at)
        battery_out = await self.drone.battery()
        self._check_drift(battery_out)
        visit.leave_s, visit.battery_at_leave = self.mission_s(), battery_out
        self._event(
            "sensed", cell=cell, seconds=sensed, battery=battery_out, frame=visit.frame,
            frame_missing=visit.frame_missing, fix=visit.fix,
        )  # fmt: skip
        self.state = "flying"
        return visit

    async def _land_home(self, result: FlightResult, span: int, leg_began: float) -> bool:
        """Fly back to the pad and land; False if a hold came while the way home waited for the airspace.

        No battery-reserve check on the way home: going home is what the reserve asks for.
        """
        last_cell_at = self.mission_s()
        if await self._leg(span, self.pad, check_reserve=False) is None:
            return False
        if self.landing_pad is not None:
            await self._centre_on(self.landing_pad)
        await self.drone.land()
        if self.airspace is not None:
            self.airspace.landed()
        result.time_s = self.mission_s() - leg_began
        result.last_cell_to_landed_s = self.mission_s() - last_cell_at
        await self._stop_camera()
        await asyncio.sleep(0.3 / self.time_factor + 0.2)  # let the battery reading settle
        result.battery_end = await self.drone.battery()
        result.energy_measured_j = self._measured_j(result.battery_start, result.battery_end)
        result.status = "landed"
        self.state = "landed"
        self._event("landed", battery=result.battery_end, energy_measured_j=result.energy_measured_j,
                    **self._on_station())  # fmt: skip
        return True

    def _on_station(self) -> dict[str, int]:
        return {} if self.landing_station is None else {"station": self.landing_station}

    async def _centre_on(self, pad: MissionPad) -> None:
        """Over a station's mission pad: centre on it before landing (``mon``, the pad's fix, ``go 0 0
        z speed m<id>``); the way from the map's last fix crosses bare floor, and dead reckoning
        alone landed 15-19 cm off. A pad out of sight (or lost meanwhile) leaves the landing where
        dead reckoning put it, and the event says so. Its seconds are hovering in no plan."""
        began = self.mission_s()
        try:
            await self.drone.mission_pads(True)
        except DroneUnresponsive:
            raise
        except DroneError as exc:  # (refused: it lands where it is, as without a pad)
            self._event("station-pad", pad=pad.id, seen=False, centred=False, offset_cm=None, error=str(exc))
            return
        looker = PadLocaliser(self.mission, (pad,))
        settled = time.monotonic() + self.mission.execution.frame_settle_s / self.time_factor
        fix, seen = await looker.look(self.drone, self._flown, settled)
        centred = None if seen is None else await looker.correct(self.drone, seen, self.pad)
        if centred is not None:
            self._flown = self.pad
        self.rules.hovered(self.mission_s() - began, planned=False)
        self._event("station-pad", pad=pad.id, seen=seen is not None, centred=centred is not None,
                    offset_cm=None if fix.offset_cm is None else round(fix.offset_cm, 1))  # fmt: skip

    async def _fail(self, result: FlightResult, exc: DroneError, leg_began: float) -> None:
        """The drone refused or stopped answering: the leg fails (landing asked once, in the air)."""
        result.error = str(exc)
        result.time_s = self.mission_s() - leg_began
        self.state = "failed"
        if isinstance(exc, PreflightFailed):
            self._event("preflight-failed", reason=str(exc), check=exc.check)
            self._event("failure", reason=str(exc))
        else:
            self._event("failure", reason=str(exc))
            await self._safe_landing()

    async def _hold(self, result: FlightResult, leg_began: float) -> None:
        """End this leg in the air: hover at the current cell until ``resume`` brings the next plan."""
        self.rules.state.hold_requested = False
        battery = await self.drone.battery()
        self._held_battery = battery
        result.status = "holding"
        result.battery_end = battery
        result.time_s = self.mission_s() - leg_began
        if result.battery_start >= 0:
            result.energy_measured_j = self._measured_j(result.battery_start, battery)
        self.state = "holding"
        self.rules.state.held = True
        self._held_since = self.mission_s()
        self._event("holding", cell=self.cell, battery=battery)
        self._holder = asyncio.ensure_future(self._hold_position())

    async def _stop(self, result: FlightResult, reason: str, leg_began: float) -> None:
        """End the trip on purpose: at the battery reserve fly home first; on land-all land where it is."""
        result.status = "stopped"
        result.error = reason
        state = self.drone.latest()
        manner = self.rules.stop_manner(reason, self.airspace is not None, state is not None)
        if manner == "on the ground":
            self.state = "landed"
            self._event("landed", reason=reason, battery=self.battery_start)
            result.time_s = 0.0
            return
        try:
            await self._come_down(manner, reason, None if state is None else state.battery)
        except DroneError as exc:
            result.error = f"{reason}; then: {exc}"
        result.time_s = self.mission_s() - leg_began
        battery = await self.drone.battery() if self.drone.latest() is not None else None
        result.battery_end = battery
        if battery is not None and result.battery_start >= 0:
            result.energy_measured_j = self._measured_j(result.battery_start, battery)
        self.state = "landed"
        home = manner == "fly home and land"
        self._event("landed", reason=reason, battery=battery, **(self._on_station() if home else {}))

    async def _come_down(self, manner: StopManner, reason: str, battery: int | None) -> None:
        """Land the way ``stop_manner`` chose (see ``trip_rules.StopManner``)."""
        if manner == "land here":
            # Battery reserve, or an airspace that cannot be flown: another drone may be on the
            # way home, or waiting for this one's space; a vertical landing stays in its own.
            self._event("battery-reserve" if reason == "battery reserve" else "airspace-landing",
                        battery=battery, where="in place")  # fmt: skip
            await self._land_here()
        elif manner == "fly home and land":
            self._event("battery-reserve", battery=battery)
            await self._go_home()
            await self.drone.land()
        else:
            if self._landing is None:  # stopped before ``land_now`` could act (during the takeoff)
                self._landing = asyncio.ensure_future(self.drone.land_now())
            await self._landing  # (the landing ``land_now`` started: its failure is this flight's error)
            await self.drone.wait_landed(max(5.0, 10.0 / self.time_factor))

    async def _safe_landing(self) -> None:
        """After a failure: ask for a landing once; a drone that does not answer lands by itself (15 s)."""
        with contextlib.suppress(DroneError, TimeoutError):
            await asyncio.wait_for(self.drone.land(), 10.0)
