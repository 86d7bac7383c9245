"""What one agent knows of the whole mission, from the mesh alone: who is in the air, who is
done, what has been sensed, and whether the swarm has to re-plan.

Every agent follows every drone's events, the operator's ``control`` and membership, so every
agent reaches the same conclusions without a coordinator: the same triggers, the same failed
drones, and (summed per drone in id order, each drone's events in publication order) the same
sensed seconds per cell, bit for bit. That is what lets the survivors start the same next
round with the same target.
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np

from swarmsense.drivers.clock import Clock
from swarmsense.mission.flight.executor import POSITION_LOST, Flight
from swarmsense.mission.flight.turns import TripGate
from swarmsense.mission.swarm.airspace_board import AirspaceBoard
from swarmsense.transport.bridge import Inbox
from swarmsense.transport.envelope import EnvelopeError, decode
from swarmsense.transport.keys import KeySpace, agent_of
from swarmsense.transport.membership import CONFIRM_S

FINISHED = {"landed", "failure", "skipped", "holding"}
"""Events that end a drone's part in a round ("holding": it hovers in the air for the next round's plan)."""
EARLY_LIMIT = 10_000
"""Events of rounds not begun here yet that are kept at most (a few per drone are expected)."""
GRACE_S = 1.0
"""How long this agent's last events get to arrive before its token goes (at its exit)."""


CASCADE_ROUNDS = 2
"""Rounds in a row re-planned for the same kind of host-like fault, after which one more of that
kind re-plans no more (the round flies on without the drone)."""
CASCADING = ("timeout", "refused")
"""Fault kinds a busy host causes (a reply or state that came late, a motion sent while the last ran)."""


def fault_kind(reason: str) -> str:
    """What kind of trigger ``reason`` is: ``timeout``, ``refused``, ``reserve``, ``departure``,
    ``drift``, ``operator`` or ``other`` (from the words the flight and the monitor use)."""
    words = reason.lower()
    if "operator" in words:
        return "operator"
    if "left the mesh" in words:
        return "departure"
    if "battery reserve" in words:
        return "reserve"
    if "drifted" in words:
        return "drift"
    if any(w in words for w in ("no reply", "did not return", "no state", "no word")):
        return "timeout"
    if "refused" in words:
        return "refused"
    return "other"


def cascading(kinds: list[str], kind: str) -> bool:
    """Whether a fault of ``kind`` after rounds triggered by ``kinds`` is one of a cascade."""
    recent = kinds[-CASCADE_ROUNDS:]
    return kind in CASCADING and len(recent) == CASCADE_ROUNDS and all(k == kind for k in recent)


class MissionMonitor:
    def __init__(self, keys: KeySpace, fleet: list[int], cells: int, airspace: AirspaceBoard | None = None) -> None:
        self.keys = keys
        self.airspace = airspace
        """The shared airspace's board when several drones fly at once (None: one at a time)."""
        self.fleet = list(fleet)
        self.cells = cells
        self.run = 0
        self.slot: int | None = None
        """A mission over slots: the slot whose sorties this round flies (its events say it), or None."""
        self.members: list[int] = list(fleet)
        self.finished: set[int] = set()
        self.airborne: set[int] = set()
        self.failed: set[int] = set()
        """Drones that cannot fly again: failed, stopped at the battery reserve or with its position
        lost, or their agent left."""
        self.holding: set[int] = set()
        """Drones hovering in the air at the end of their round, waiting for the next round's plan."""
        self.ended_holding: set[int] = set()
        """Members whose trip of this round ended holding: members of the next round whatever their
        hold's failsafe does meanwhile (``usable``)."""
        self.sensed: dict[int, list[tuple[int, float]]] = {d: [] for d in fleet}
        self.trigger: str | None = None
        self.trigger_kinds: list[str] = []
        """The kind (``fault_kind``) of each round's re-planning trigger, in order: every agent's the same."""
        self.cascades: list[dict[str, Any]] = []
        """Faults that did not re-plan (``cascading``): run, kind, reason."""
        self.departed: set[int] = set()
        """Agents whose ``alive`` token vanished during this round and stayed away (reset with every round)."""
        self.returned = 0
        """Tokens that vanished and came back within ``CONFIRM_S``: agents that were only slow."""
        self._vanished: dict[int, int] = {}
        """Agents whose token is away, each with the number of its vanish (a later vanish has its own timer)."""
        self._vanishes = 0
        self._early: list[tuple[tuple[int, int], int, dict[str, Any]]] = []
        """((run, slot), drone, body) of events of rounds not begun here yet (``start_round`` applies them)."""
        self.requirements: list[float] | None = None
        self.land_all = False
        self.slotted = False
        """A mission over slots: a trigger re-plans at the next slot's boundary, so the slot's sorties
        fly on as planned (no holds, the gate stays open): a drone held, or kept waiting on a station,
        would stand where the plans have another drone land."""
        self.on_station: dict[int, int] = {}
        """Drone -> the station it landed on and has not left (from every member's landing events)."""
        self.gate = TripGate(self.members)
        self.flights: dict[int, Flight] = {}
        self._changed = asyncio.Event()

    # ------------------------------------------------------------------ rounds
    def trip_order(self, members: list[int]) -> list[int]:
        """The next round's take-off order: the drones already in the air first, then by id.

        Every agent computes the same order: a round ends only when every member's finishing
        event (``holding`` included) has arrived.
        """
        held = sorted(d for d in members if d in self.holding)
        return held + sorted(d for d in members if d not in self.holding)

    def start_round(self, run: int, members: list[int], max_airborne: int, slot: int | None = None) -> TripGate:
        """A round's trips begin (with ``slot``: one slot's sorties of a mission over slots, a round
        of trips of their own within the EPOS round ``run``)."""
        key = (run, slot or 0)
        early = [(d, body) for r, d, body in self._early if r == key]
        self.run, self.slot, self.members = run, slot, list(members)
        self.finished, self.trigger, self.departed, self.ended_holding = set(), None, set(), set()
        self.flights = {}
        self._early = [e for e in self._early if e[0] > key]
        self.gate = TripGate(self.members, max_airborne)
        if self.airspace is not None:
            self.airspace.start_round(str(run) if slot is None else f"{run}.{slot}", self.members)
        for drone, body in early:  # what came before this round began here
            self._round_event(drone, body)
        return self.gate

    def _finish(self, drone: int) -> None:
        self.finished.add(drone)
        self.airborne.discard(drone)
        self.gate.finish(drone)
        self._changed.set()

    def _confirm(self, agent: int, vanish: int, run: int) -> None:
        """``agent``'s token is still away ``CONFIRM_S`` after vanish number ``vanish``: it left."""
        if self._vanished.get(agent) != vanish:
            return  # it came back (and may have vanished again: that vanish has its own timer)
        del self._vanished[agent]
        self.failed.add(agent)  # gone: it will not fly again
        self.departed.add(agent)
        if self.airspace is not None:
            self.airspace.freeze(agent)  # its drone may hover where it was until it lands by itself
        self._departed(agent, run)

    def _departed(self, agent: int, run: int) -> None:
        if run != self.run or agent in self.finished:
            return
        self._finish(agent)  # nobody will fly it any more
        if agent in self.members:
            self._replan(f"run {self.run}: agent {agent} left the mesh during the flights")

    def _replan(self, reason: str) -> None:
        if self.trigger is None and not self.land_all:
            kind = fault_kind(reason)
            if cascading(self.trigger_kinds, kind):
                # The same host-like fault for the third round in a row: not the fleet's. Say so,
                # and let the others fly their plans on rather than holding them for a new one.
                self.cascades.append({"run": self.run, "kind": kind, "reason": reason})
                self._changed.set()
                return
            self.trigger = reason
            self.trigger_kinds.append(kind)
            if self.slotted:
                self._changed.set()
                return
            self.gate.stop()  # the drones still waiting for their turn re-plan instead of flying
            for flight in self.flights.values():
                flight.request_hold()  # the drones in the air hover where they are for their new plans
        self._changed.set()

    def blocked(self, usable: list[int]) -> tuple[int, ...]:
        """The stations a drone that flies no more stands on (one per such drone, in drone order)."""
        return tuple(k for d, k in sorted(self.on_station.items()) if d not in usable)

    def usable(self, live: set[int]) -> list[int]:
        """The next round's members: the live agents of the fleet whose drones can fly again.

        A drone that ended this round holding is one of them even if its hold's failsafe brought
        it down since (the battery reserve): that landing's event reaches each agent at its own
        moment, its own agent first, and counted by some agents and not others it split the
        members (its agent left the round the others waited for it in: a CI run of the energy
        drift test). Its agent plans it from the ground, and the next round's trip says how it
        came down (``Flight.resume``)."""
        return sorted((live & set(self.fleet)) - (self.failed - self.ended_holding))

    def settle_s(self, lease_s: float) -> float:
        """How long to let tokens settle before reading the membership for the next round.

        After a departure, the lease plus a margin, so that every agent sees the lost member's
        token gone and computes the same members. Without one (an operator ``replan``, energy
        drift, a failed or reserve-landed drone whose agent is still there), nothing is to
        vanish: no wait, and the drones in the air hold for the EPOS round alone.
        """
        return lease_s + 0.5 if self.departed else 0.0

    @property
    def round_over(self) -> bool:
        return not self.airborne and all(d in self.finished for d in self.members)

    async def wait_round_over(self, timeout: float, clock: Clock) -> bool:
        """Until every member's trip of the round ended; ``timeout`` drone seconds at most without
        one ending (a hundred drones' round lasts many waves of trips: each ending is progress)."""
        return await clock.wait_progress(self._changed, lambda: self.round_over, lambda: len(self.finished), timeout)

    def sensed_total(self) -> np.ndarray:
        """Seconds sensed per cell by every drone so far, summed in a fixed order (drone id, then events)."""
        total = np.zeros(self.cells)
        for drone in sorted(self.sensed):
            per_drone = np.zeros(self.cells)
            for cell, seconds in self.sensed[drone]:
                per_drone[cell] += seconds
            total = total + per_drone
        return total

    def remaining(self, required: list[float]) -> np.ndarray:
        return np.maximum(0.0, np.asarray(required, dtype=np.float64) - self.sensed_total())

    # ------------------------------------------------------------------ the mesh
    async def follow(self, inbox: Inbox) -> None:
        while True:
            key, value = await inbox.get()
            self.feed(key, value)

    def feed(self, key: str, value: bytes | bool) -> None:
        if isinstance(value, bool):
            agent = agent_of(key)
            if agent is None or not key.startswith(self.keys.alive_all[:-1]) or agent not in self.fleet:
                return
            if value:
                if self._vanished.pop(agent, None) is not None:
                    self.returned += 1  # back in time: it was only slow, its drone flies on
                return
            # A suspect for CONFIRM_S (``transport.membership``): a slow agent's token comes back,
            # and re-planning in flight for it would be needless. Meanwhile its drone's claims stand
            # as last known, and the schedule keeps everyone else waiting on its unfinished parts.
            # The wait also lets its last events arrive (data and declarations travel on different
            # priorities) before deciding whether it left unfinished.
            self._vanishes += 1
            self._vanished[agent] = self._vanishes
            asyncio.get_running_loop().call_later(CONFIRM_S, self._confirm, agent, self._vanishes, self.run)
            return
        try:
            envelope = decode(value)
        except EnvelopeError:
            return
        if envelope.mission != self.keys.mission:
            return
        body = envelope.body
        if key == self.keys.control:
            self._control(body)
            return
        drone = agent_of(key)
        if drone is None or envelope.sender != drone or drone not in self.fleet:
            return
        if key.endswith("/airspace"):
            if self.airspace is not None:
                self.airspace.feed(drone, body)
            return
        kind = body.get("kind")
        if self.airspace is not None and kind in ("failure", "landed", "skipped"):
            if kind == "failure":
                self.airspace.freeze(drone)
            else:
                self.airspace.landed(drone)
        if kind == "sensed":
            cell, seconds = body.get("cell"), body.get("seconds")
            if isinstance(cell, int) and 0 <= cell < self.cells and isinstance(seconds, (int, float)):
                self.sensed[drone].append((cell, float(seconds)))
            return
        if kind == "preflight" and isinstance(body.get("serial"), str):
            for flight in self.flights.values():
                flight.known_serials.setdefault(body["serial"], drone)
            return
        slot = body.get("slot")
        trips, now = (envelope.run, slot if isinstance(slot, int) else 0), (self.run, self.slot or 0)
        if trips > now:
            # Of a round that has not begun here yet: an agent that ended its planning first may
            # already have taken off, or skipped (a plan to stay). Dropped, that drone would never
            # count as finished here, and this agent would wait for it, then take its exit for a
            # departure. Kept for ``start_round`` (bounded: a flood is dropped). A slot's sorties
            # are such a round too: a drone may take off for the next slot a moment before here.
            if len(self._early) < EARLY_LIMIT:
                self._early.append((trips, drone, body))
            return
        if trips != now:
            return
        self._round_event(drone, body)

    def _round_event(self, drone: int, body: dict[str, Any]) -> None:
        """One of ``drone``'s events of the current round: who is airborne, finished, failed."""
        kind = body.get("kind")
        if kind in ("takeoff", "continued"):
            self.airborne.add(drone)
            self.holding.discard(drone)
            self.on_station.pop(drone, None)
        elif kind == "energy-drift":
            self._replan(f"run {self.run}: drone {drone}'s measured energy drifted beyond the plan")
        elif kind in FINISHED:
            if kind == "landed" and isinstance(body.get("station"), int):
                self.on_station[drone] = body["station"]
            self._finish(drone)
            (self.holding.add if kind == "holding" else self.holding.discard)(drone)
            if kind == "holding":
                self.ended_holding.add(drone)
            if kind == "failure":
                self.failed.add(drone)
                self._replan(f"run {self.run}: drone {drone} failed: {body.get('reason', '')}")
            elif kind == "landed" and body.get("reason") == "battery reserve":
                self.failed.add(drone)
                self._replan(f"run {self.run}: drone {drone} landed at its battery reserve")
            elif kind == "landed" and str(body.get("reason", "")).startswith(POSITION_LOST):
                # Down where it is, which nobody knows to the claims' width: flown again from its
                # belief, its takeoff met a drone passing over at 20.7 cm (chaos seed 5071).
                self.failed.add(drone)
                self._replan(f"run {self.run}: drone {drone} lost its position and landed where it is")

    def stop_here(self, reason: str) -> bool:
        """Land this process's drones where they are and start no more trips (an operator's
        SIGINT/SIGTERM to this agent: a land-all of its own). True if a flight was under way: one
        in the air. A trip still on the ground ("waiting": for its turn, or skipped for a
        re-planning round) is not; counted, it kept a stopped agent planning a round (chaos seeds
        4044 and 4058: a drone took off 22 s after the stop)."""
        under_way = any(f.state not in ("waiting", "landed", "failed") for f in self.flights.values())
        self.land_all = True
        for flight in self.flights.values():
            flight.land_now(reason)
        self.gate.stop()
        self._changed.set()
        return under_way

    def _control(self, body: dict[str, Any]) -> None:
        command = body.get("command")
        if command == "land-all":
            self.land_all = True
            for flight in self.flights.values():
                flight.land_now("land-all", bool(body.get("emergency", False)))
            self.gate.stop()
            self._changed.set()
        elif command == "replan":
            requirements = body.get("requirements")
            if isinstance(requirements, list) and len(requirements) == self.cells:
                try:
                    self.requirements = [max(0.0, float(r)) for r in requirements]
                except (TypeError, ValueError):
                    return
            self._replan("operator replan" + (" with new requirements" if requirements else ""))
