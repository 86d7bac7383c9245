"""The take-off order: who may fly now, decided alike by every agent without a coordinator.

Every agent hears every drone's finishing events (``landed``, ``failure``, ...) and feeds them
to its own ``TripGate``; the same events in any order give every agent the same answer.
"""

from __future__ import annotations

import asyncio

from swarmsense.drivers.clock import Clock


class TripGate:
    """Take-off order: the fleet's sorted ids, at most ``max_airborne`` trips at once.

    Drone ``i`` may take off once every drone at least ``max_airborne`` places ahead of it
    has finished (landed or failed, or its agent left the mesh). With 1, trips run one at a
    time, as in the paper.
    """

    def __init__(self, order: list[int], max_airborne: int = 1) -> None:
        self.order = list(order)
        self.max_airborne = max_airborne
        self.finished: set[int] = set()
        self.stopped = False
        self._changed = asyncio.Event()

    def finish(self, drone: int) -> None:
        if drone in self.order and drone not in self.finished:
            self.finished.add(drone)
            self._changed.set()

    def ahead(self, drone: int) -> list[int]:
        index = self.order.index(drone)
        return self.order[: max(0, index - self.max_airborne + 1)]

    def may_start(self, drone: int) -> bool:
        return self.stopped or all(d in self.finished for d in self.ahead(drone))

    def stop(self) -> None:
        """Everybody's turn now (land-all: the waiting flights end at once, without taking off)."""
        self.stopped = True
        self._changed.set()

    async def wait_turn(self, drone: int, timeout: float, clock: Clock) -> None:
        """Until ``drone`` may take off; ``timeout`` drone seconds at most without one of the drones
        ahead landing (a long fleet's last drones wait for many waves, each one landing in turn;
        the drones ahead fly on drone time: a held clock makes the bound longer in real time)."""
        if not await clock.wait_progress(
            self._changed, lambda: self.may_start(drone), lambda: self._landed_ahead(drone), timeout
        ):
            waiting = [d for d in self.ahead(drone) if d not in self.finished]
            raise TimeoutError(f"drone {drone} waited {timeout:g} drone s for one of drones {waiting} to land")

    def _landed_ahead(self, drone: int) -> int:
        return sum(d in self.finished for d in self.ahead(drone))
