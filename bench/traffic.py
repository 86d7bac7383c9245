"""The vehicle detector's cost and accuracy on this machine (2 cores: nothing else running).

``count_vehicles`` on H.264-decoded frames of the traffic example: every cell's centre, a little
off (1-3 cm, a degree of heading), from heights 8 % below to 8 % above the one the detector is
told (a Tello's reading is that far off), at instants spread over the traffic's hour; with and
without the flight's registration of the frame given (``first``, as in flight); the share it
counts right. The camera's own cost with traffic is ``bench/video.py --mission
examples/traffic.toml --traffic``. Usage: .venv/bin/python bench/traffic.py [--instants N]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from swarmsense.drivers.camera import h264_round_trip
from swarmsense.drivers.downward import render_downward
from swarmsense.drivers.vehicles import paint
from swarmsense.mission.flight.counting import count_vehicles, first_fix
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import camera_scene
from swarmsense.mission.results.detection import totals

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "traffic.toml"


def detector(instants: int) -> dict[str, float]:
    mission = load_mission(EXAMPLE)
    scene, vehicles = camera_scene(mission), mission.vehicles()
    assert vehicles is not None
    rng = np.random.default_rng(11)
    beliefs, truths, pictures = [], [], []
    for k in range(instants):
        for cell in range(16):
            row, col = divmod(cell, 4)
            centre = ((col + 0.5) * 42, (row + 0.5) * 29.5)
            height = 40 * (0.92 + 0.16 * ((k * 16 + cell) % 9) / 8)  # (0.92, 0.94 ... 1.08 of 40 cm)
            off = rng.uniform(1, 3) * np.exp(1j * rng.uniform(0, 2 * np.pi))
            pose = (centre[0] + off.real, centre[1] + off.imag, height, rng.uniform(-1, 1))
            t = 3600 * (k + 0.5) / instants
            picture, true = paint(render_downward(scene, *pose), scene, pose, vehicles, t)
            beliefs.append(centre)
            truths.append(true)
            pictures.append(picture)
    decoded = h264_round_trip(pictures)
    alone, given, rows = [], [], []
    for frame, belief, true in zip(decoded, beliefs, truths, strict=True):
        began = time.perf_counter()
        count = count_vehicles(frame, scene, belief, 40.0, mission.vehicle_size())
        alone.append(1000 * (time.perf_counter() - began))
        first = first_fix(frame, scene, belief, 40.0)
        began = time.perf_counter()
        count_vehicles(frame, scene, belief, 40.0, mission.vehicle_size(), first)
        given.append(1000 * (time.perf_counter() - began))
        rows.append({"counted": count.vehicles, "true": true, "missing": count.reason})
    figures = totals(rows)
    return {"median_ms": statistics.median(alone), "p95_ms": float(np.percentile(alone, 95)),
            "median_ms_given_fix": statistics.median(given), "accuracy": figures["accuracy"],
            "exact_share": figures["exact_share"], "counted": figures["counted_visits"],
            "frames": len(pictures)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instants", type=int, default=4, help="instants per cell (16 frames each)")
    found = detector(parser.parse_args().instants)
    print(
        f"detector: {found['median_ms']:.0f} ms per frame median ({found['p95_ms']:.0f} ms p95), "
        f"{found['median_ms_given_fix']:.0f} ms given the flight's registration; counted {found['counted']} of "
        f"{found['frames']} frames, accuracy {found['accuracy'] * 100:.1f} %, exact {found['exact_share'] * 100:.0f} %"
    )


if __name__ == "__main__":
    main()
