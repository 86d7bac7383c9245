"""What an emulated fleet costs this machine (``mission/swarm/pace.py``): measured by a launch,
said by the next one when the fleet asked for would need more cores than there are."""

from __future__ import annotations

import pytest

from swarmsense.mission.swarm import pace
from swarmsense.mission.swarm.pace import Pace


def test_a_launch_that_used_its_cores_measures_what_one_drone_costs():
    # 10 drones at x40 achieved kept 1.6 cores busy: 4 ms of CPU per drone per drone-second.
    measured = pace.measure(cpu_s=160.0, wall_s=100.0, drones=10, requested=50.0, achieved=40.0)
    assert measured == Pace(pytest.approx(0.004), 10, 50.0, 40.0)
    assert pace.measure(160.0, 100.0, 10, 50.0, None) is None  # (no fleet clock: nothing measured)


def test_a_fleet_too_large_for_the_factor_is_said_with_the_factor_to_expect():
    measured = Pace(0.004, 10, 50.0, 40.0)
    assert measured.warning(drones=10, factor=50.0, cores=2) is None  # 2.0 cores: it keeps up
    line = measured.warning(drones=100, factor=50.0, cores=2)
    assert line is not None and "about 20.0 CPU cores" in line and "expect about x5" in line
    assert measured.expected_factor(100, 50.0, 2) == pytest.approx(5.0)


def test_the_measure_is_kept_and_a_file_that_is_not_one_is_no_measure(tmp_path):
    path = tmp_path / "cache" / "pace.json"
    assert pace.load(path) is None
    pace.save(Pace(0.004, 10, 50.0, 40.0), path)
    assert pace.load(path) == Pace(0.004, 10, 50.0, 40.0)
    for text in ("not json", "{}", '{"cores_per_drone": "x", "drones": 1, "requested": 1, "achieved": 1}',
                 '{"cores_per_drone": -1, "drones": 1, "requested": 1, "achieved": 1}'):  # fmt: skip
        path.write_text(text)
        assert pace.load(path) is None
