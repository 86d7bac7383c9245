"""A stock djitellopy 2.5.0 program that finds its drone in ``swarmsense emulate --addresses FILE``.

As the guide says: djitellopy sends to ``(host, Tello.CONTROL_UDP_PORT)`` but also *binds* that
port locally, so a drone listening on another port is reached by setting the instance's ``address``
after ``Tello(host)``, not the class's port. Prints one JSON document of what each call did.
Usage: python stock_reach.py ADDRESSES.json DRONE_ID
"""

from __future__ import annotations

import json
import sys

from djitellopy import Tello


def main() -> None:
    with open(sys.argv[1], encoding="utf-8") as handle:
        rows = json.load(handle)
    drone = next(row for row in rows if row["id"] == int(sys.argv[2]))
    tello = Tello(drone["host"])
    tello.address = (drone["host"], drone["command_port"])  # the drone's own port, not 8889
    results: dict = {"address": list(tello.address)}
    tello.connect()  # (waits for the first state packet, sent to this program's 8890)
    results["battery"] = tello.get_battery()
    results["sdk"] = tello.query_sdk_version()
    results["serial"] = tello.query_serial_number()
    tello.takeoff()
    tello.move_up(30)
    results["height"] = tello.get_height()
    tello.land()
    tello.end()
    print(json.dumps(results))


if __name__ == "__main__":
    main()
