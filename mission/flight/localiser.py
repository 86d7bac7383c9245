"""The flight's eyes: a frame from the drone, registered off the event loop (``flight.localise``),
or, without video, the mission pad it sees (``PadLocaliser``).

A thin shell: it waits for the frame the flight asks for, reads the drone's height (the scale of
the picture), and runs ``register`` in a worker thread, so that ten drones' registrations (a few
ms each on this project's 2-core host, 20 beside a CPU hog) never stall their agents' loops. The
map's picture is made before the takeoff (``prepare``), in that thread too.
"""

from __future__ import annotations

import asyncio
import math
import time

from swarmsense.drivers.base import Drone, DroneError, DroneUnresponsive
from swarmsense.drivers.downward import CameraScene
from swarmsense.drivers.frame import Frame
from swarmsense.drivers.mission_pads import MissionPad, from_pad, seen, to_pad
from swarmsense.drivers.state import DroneState
from swarmsense.mission.flight.localise import CORRECTION_SPEED_CM_S, SEARCH_CM, Fix, missing, register
from swarmsense.mission.model.mission_file import Mission

STATE_WAIT_S = 0.3
"""Real seconds (past the settle) a pad reading waits for a state packet at most: three of a
Tello's 10 a second."""


def _scene(mission: Mission) -> CameraScene:
    from swarmsense.mission.model.sensing_image import camera_scene

    return camera_scene(mission)


class Localiser:
    """Registers one drone's frames against its mission's sensing map; counts what it did."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self._scene: CameraScene | None = None
        self.height_cm: float = mission.map.sensing_height_cm
        """The height last measured (``tof?``): the scale of the frames registered after it."""
        self.registered = 0
        self.failed = 0
        self.relooks = 0
        """Looks that waited once more for a late frame."""

    async def prepare(self) -> None:
        """Draw the map's picture now, on the ground: real tenths of a second that, done at the
        first cell, would be hovering (drone seconds at x50) before the first picture."""
        await self.scene()

    async def scene(self) -> CameraScene:
        if self._scene is None:
            self._scene = await asyncio.to_thread(_scene, self.mission)
        return self._scene

    async def look(
        self, drone: Drone, belief: tuple[float, float], settled: float, timeout: float, again_s: float = 0.0,
        search_cm: float = SEARCH_CM,
    ) -> Fix:  # fmt: skip
        """The first frame to arrive after ``settled`` (within ``timeout`` real s), registered within
        ``search_cm`` of ``belief``.

        None by then: ``again_s`` real seconds more for it (``relooks`` counts them). A frame is
        late or lost more often than a Tello's 0.3-0.8 s latency says: a lost datagram loses its
        frame, and an emulated fleet at x50 on a busy host delays its video by many drone seconds;
        without a fix the drone senses on dead reckoning (a CI run's picture was 10 cm off its cell).
        """
        try:
            frame = await drone.frame_after(settled, timeout)
            if frame is None and again_s > 0:
                self.relooks += 1
                frame = await drone.frame_after(settled, again_s)
        except DroneError as exc:
            return self._count(missing(f"no frame ({exc})"))
        if frame is None:
            return self._count(missing("no frame"))
        self.height_cm = float(await drone.height_cm())  # (a drone that does not answer fails the trip)
        return await self.frame(frame, belief, search_cm)

    async def frame(self, frame: Frame, belief: tuple[float, float], search_cm: float = SEARCH_CM) -> Fix:
        """``frame`` registered from where the drone believes it is, at the last measured height."""
        scene = await self.scene()
        fix = await asyncio.to_thread(register, frame.image, scene, belief, 0.0, self.height_cm, search_cm)
        return self._count(fix)

    def _count(self, fix: Fix) -> Fix:
        if fix.registered:
            self.registered += 1
        else:
            self.failed += 1
        return fix


class PadLocaliser:
    """Station mode: the mission pads on the map fix a drone that has no video (``[[map.pads]]``).

    After ``mon`` the state packets say which pad is in sight and where the drone is in its frame;
    ``go x y z speed m<id>`` flies to a point of that frame, whatever the way's error, and being a
    point 40 cm above the pad, it is a ``go`` a Tello flies however small the shift.
    """

    def __init__(self, mission: Mission, pads: tuple[MissionPad, ...] | None = None) -> None:
        """The map's pads, or ``pads`` (a station's, which a landing centres on)."""
        self.mission = mission
        known = pads if pads is not None else tuple(MissionPad(p.id, p.x_cm, p.y_cm) for p in mission.map.pads)
        self.pads = {p.id: p for p in known}

    def cells_with_pads(self, centres: list[tuple[float, float]]) -> frozenset[tuple[float, float]]:
        """The cell centres from which (at the sensing height) a pad is in sight: where fixes happen."""
        height, pads = self.mission.map.sensing_height_cm, tuple(self.pads.values())
        return frozenset(c for c in centres if seen(pads, c[0], c[1], height) is not None)

    async def look(self, drone: Drone, believed: tuple[float, float], settled: float) -> tuple[Fix, MissionPad | None]:
        """The fix the first state packet after ``settled`` gives, and its pad (no pad in sight: no fix)."""
        state = await _state_after(drone, settled, settled - time.monotonic() + STATE_WAIT_S)
        reading = None if state is None else state.pad()
        pad = None if reading is None else self.pads.get(reading[0])
        if state is None or reading is None or pad is None:
            return missing("no pad in sight" if state is not None else "no state"), None
        x, y = from_pad(pad, reading[1], reading[2])
        offset = math.dist((x, y), believed)
        return Fix(True, x, y, state.values.get("yaw", 0.0), 1.0, offset, None, 0.0, f"pad {pad.id}"), pad

    async def correct(self, drone: Drone, pad: MissionPad, target: tuple[float, float]) -> list[int] | None:
        """``go`` to ``target`` by ``pad``: the point flown to (x, y, z in its frame), or None when the
        pad was lost from sight meanwhile (the flight goes on by dead reckoning)."""
        tx, ty = (round(v) for v in to_pad(pad, *target))
        z = round(self.mission.map.sensing_height_cm)
        try:
            await drone.move_by_pad(tx, ty, z, CORRECTION_SPEED_CM_S, pad.id)
        except DroneUnresponsive:
            raise
        except DroneError:
            return None
        return [tx, ty, z]


async def _state_after(drone: Drone, since: float, timeout: float) -> DroneState | None:
    """The drone's first state packet received after ``since`` (monotonic), within ``timeout`` real s."""
    deadline = time.monotonic() + max(0.0, timeout)
    while True:
        state = drone.latest()
        if state is not None and state.received > since:
            return state
        if time.monotonic() >= deadline:
            return None
        await asyncio.sleep(0.01)
