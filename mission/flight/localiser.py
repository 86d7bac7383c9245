"""The flight's eyes: a frame from the drone, registered off the event loop (``flight.localise``).

A thin shell: it waits for the frame the flight asks for, reads the drone's height (the scale of
the picture), and runs ``register`` in a worker thread, so that ten drones' registrations (15 ms
each on this project's 2-core host) never stall their agents' loops. The map's picture is made
before the takeoff (``prepare``), in that thread too, with OpenCV's import (0.2 s together).
"""

from __future__ import annotations

import asyncio

from swarmsense.drivers.base import Drone, DroneError
from swarmsense.drivers.downward import CameraScene
from swarmsense.drivers.frame import Frame
from swarmsense.mission.flight.localise import Fix, missing, register
from swarmsense.mission.model.mission_file import Mission


def _scene_and_opencv(mission: Mission) -> CameraScene:
    import cv2  # noqa: F401  (imported here, off the loop, once: ``register`` finds it loaded)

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

    async def prepare(self) -> None:
        """Import OpenCV and draw the map's picture now, on the ground: 0.2 real s that, done at the
        first cell, would be hovering (10 drone s at x50) before the first picture."""
        await self.scene()

    async def scene(self) -> CameraScene:
        if self._scene is None:
            self._scene = await asyncio.to_thread(_scene_and_opencv, self.mission)
        return self._scene

    async def look(self, drone: Drone, belief: tuple[float, float], settled: float, timeout: float) -> Fix:
        """The first frame to arrive after ``settled`` (within ``timeout`` real s), registered."""
        try:
            frame = await drone.frame_after(settled, timeout)
        except DroneError as exc:
            return self._count(missing(f"no frame ({exc})"))
        if frame is None:
            return self._count(missing("no frame"))
        self.height_cm = float(await drone.height_cm())  # (a drone that does not answer fails the trip)
        return await self.frame(frame, belief)

    async def frame(self, frame: Frame, belief: tuple[float, float]) -> Fix:
        """``frame`` registered from where the drone believes it is, at the last measured height."""
        scene = await self.scene()
        fix = await asyncio.to_thread(register, frame.image, scene, belief, 0.0, self.height_cm)
        return self._count(fix)

    def _count(self, fix: Fix) -> Fix:
        if fix.registered:
            self.registered += 1
        else:
            self.failed += 1
        return fix
