"""A stock djitellopy 2.5.0 program, as a user would write it from djitellopy's README, run in a
process of its own against ``swarmsense emulate --netns`` (``tests/test_emulated_world.py``).

It prints one JSON document with what each call did, so the test can check it behaved as on a Tello.
Usage: python stock_client.py HOST [HOST2]   (HOST2: also fly a TelloSwarm of both)
"""

from __future__ import annotations

import json
import sys
import time

from djitellopy import Tello, TelloSwarm


def attempt(results: dict, name: str, call) -> None:
    began = time.monotonic()
    try:
        value = call()
        results[name] = {
            "ok": True,
            "value": value if isinstance(value, (int, float, str, dict, list, type(None))) else repr(value),
        }
    except Exception as exc:  # what a user's program would see
        results[name] = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    results[name]["s"] = round(time.monotonic() - began, 2)


def main() -> None:
    hosts = sys.argv[1:]
    results: dict = {}
    tello = Tello(hosts[0])
    attempt(results, "connect", tello.connect)
    attempt(results, "get_battery", tello.get_battery)
    for query in ("query_battery", "query_attitude", "query_distance_tof", "query_wifi_signal_noise_ratio",
                  "query_sdk_version", "query_serial_number", "query_speed", "query_height", "query_flight_time",
                  "query_temperature", "query_barometer"):  # fmt: skip
        attempt(results, query, getattr(tello, query))
    attempt(results, "takeoff", tello.takeoff)
    attempt(results, "move_up", lambda: tello.move_up(30))
    attempt(results, "move_forward", lambda: tello.move_forward(30))
    attempt(results, "move_back", lambda: tello.move_back(30))
    attempt(results, "move_left", lambda: tello.move_left(30))
    attempt(results, "move_right", lambda: tello.move_right(30))
    attempt(results, "move_down", lambda: tello.move_down(30))
    attempt(results, "rotate_clockwise", lambda: tello.rotate_clockwise(90))
    attempt(results, "rotate_counter_clockwise", lambda: tello.rotate_counter_clockwise(90))
    attempt(results, "go_xyz_speed", lambda: tello.go_xyz_speed(50, 0, 0, 50))
    attempt(results, "curve_xyz_speed", lambda: tello.curve_xyz_speed(50, 50, 0, 100, 0, 0, 30))
    attempt(results, "flip_forward", tello.flip_forward)
    attempt(results, "flip_back", tello.flip_back)
    attempt(results, "send_rc_control", lambda: tello.send_rc_control(0, 20, 0, 0))
    time.sleep(0.5)
    attempt(results, "send_rc_control_stop", lambda: tello.send_rc_control(0, 0, 0, 0))
    attempt(results, "move_after_rc", lambda: tello.move_forward(30))
    attempt(results, "get_yaw", tello.get_yaw)
    attempt(results, "get_temperature", tello.get_temperature)
    attempt(results, "emergency", tello.emergency)
    time.sleep(0.5)
    attempt(results, "takeoff_after_emergency", tello.takeoff)
    attempt(results, "streamon", tello.streamon)
    attempt(results, "set_video_direction", lambda: tello.set_video_direction(Tello.CAMERA_DOWNWARD))
    frames = {}

    def read_frames():
        reader = tello.get_frame_read()
        deadline = time.monotonic() + 15
        while reader.frame is None or not reader.frame.any():
            if time.monotonic() > deadline:
                raise TimeoutError("no decoded frame")
            time.sleep(0.05)
        frames["shape"] = list(reader.frame.shape)
        reader.stop()
        return frames["shape"]

    attempt(results, "get_frame_read", read_frames)
    attempt(results, "streamoff", tello.streamoff)
    attempt(results, "land", tello.land)
    if len(hosts) > 1:
        swarm = TelloSwarm.fromIps(hosts)
        attempt(results, "swarm_connect", swarm.connect)
        attempt(results, "swarm_takeoff", swarm.takeoff)
        attempt(results, "swarm_move_up", lambda: swarm.move_up(30))
        attempt(results, "swarm_parallel", lambda: swarm.parallel(lambda i, t: t.move_forward(30 + 10 * i)))
        attempt(results, "swarm_land", swarm.land)
        attempt(results, "swarm_battery", lambda: [t.get_battery() for t in swarm])
    print(json.dumps(results), flush=True)


if __name__ == "__main__":
    main()
