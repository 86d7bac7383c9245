"""The emulated camera's cost: render + encode + send per frame and CPU per streaming drone.

Streams the downward (320x240) and the forward (960x720) camera of one emulated drone for a few
seconds each to a local socket and reports the stream's own timing and the process's CPU. With
``--traffic`` the mission's vehicles (``[map] traffic``) are painted into the downward frames,
moving (the traffic's clock started).
Usage: .venv/bin/python bench/video.py [--seconds S] [--mission FILE] [--traffic] [--hover]
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import time

from swarmsense.drivers.emulator import EmulatedFleet, EmulatorConfig, PowerFigures
from swarmsense.drivers.loopback import claim
from swarmsense.drivers.vehicles import TrafficClock
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import camera_scene

POWER = PowerFigures(hover_w=31.8, maneuver_w=31.92, battery_j=15048.0)
EXAMPLE = __file__.rsplit("/", 2)[0] + "/examples/paper.toml"


async def measure(seconds: float, mission_file: str, traffic: bool, hover: bool = False) -> None:
    mission = load_mission(mission_file)
    vehicles = mission.vehicles() if traffic else None
    if traffic and vehicles is None:
        raise SystemExit(f"{mission_file}: no [map] traffic to paint")
    clock = None if vehicles is None else TrafficClock(vehicles, epoch_s=0.0)
    held = claim(1)  # (a loopback address of this run's own, any free port: beside anything else)
    config = EmulatorConfig(
        held.host(1), POWER, port=0, time_factor=1.0, scene=camera_scene(mission), pad_cm=(21.0, 14.75), traffic=clock
    )
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as video,
    ):
        client.bind(("127.0.0.1", 0))
        video.bind(("127.0.0.1", 0))
        video.setblocking(False)
        async with EmulatedFleet([config]) as fleet:
            drone = fleet.drones[config.host]
            for text in ("command", f"port {client.getsockname()[1]} {video.getsockname()[1]}", "streamon"):
                client.sendto(text.encode(), drone.address)
                await asyncio.sleep(0.05)
            cameras = [("downward 320x240" + (", with traffic" if traffic else ""), True), ("forward 960x720", False)]
            for label, downward in cameras[:1] if traffic else cameras:
                drone.downvision = downward
                await asyncio.sleep(0.5)
                stats = drone.stream.stats
                frames0, busy0, bytes0 = stats.frames, stats.busy_s, stats.bytes
                cpu0, wall0 = time.process_time(), time.monotonic()
                while time.monotonic() - wall0 < seconds:
                    if not hover:
                        drone.pose.x += 0.5  # a moving drone: a new picture every frame
                    await asyncio.sleep(0.01)
                    try:
                        while True:
                            video.recv(2048)
                    except BlockingIOError:
                        pass
                frames = stats.frames - frames0
                wall = time.monotonic() - wall0
                print(
                    f"{label}: {frames / wall:.1f} fps, {1000 * (stats.busy_s - busy0) / frames:.2f} ms per frame "
                    f"(render + encode + send), {8 * (stats.bytes - bytes0) / wall / 1e6:.2f} Mbit/s, "
                    f"process CPU {100 * (time.process_time() - cpu0) / wall:.1f} % of a core"
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--mission", default=EXAMPLE, help="whose map the camera sees (default the paper's)")
    parser.add_argument("--traffic", action="store_true", help="paint the mission's vehicles into the frames")
    parser.add_argument(
        "--hover", action="store_true", help="the drone stands still (without traffic: the same picture, cached)"
    )
    args = parser.parse_args()
    asyncio.run(measure(args.seconds, args.mission, args.traffic, args.hover))


if __name__ == "__main__":
    main()
