"""Truth beside belief from a run folder's files (``mission.results.truth``), without a flight."""

from __future__ import annotations

import json

import pytest
from meshkit import write_mission

from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.truth import error_summary, position_errors


def _run(tmp_path, track: list[list[float]]):
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator"))
    agent = tmp_path / "agents" / "agent-1"
    agent.mkdir(parents=True)
    records = [
        {"event": "flight-event", "kind": "takeoff", "monotonic": 10.0, "run": 1},
        {"event": "flight", "monotonic": 20.0, "run": 1, "visits": [{"cell": 5, "arrive_s": 4.5}]},
    ]
    (agent / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    commands = [{"virtual_s": 100.0, "command": "takeoff", "reply": "ok"}]
    log = {"192.0.2.1": {"drone": 1, "commands": commands, "track": track}, "airspace": {}}
    (tmp_path / "emulator.json").write_text(json.dumps(log))
    return mission


def test_each_sensed_cell_is_compared_with_where_the_track_says_the_drone_was(tmp_path):
    x, y = Grid.of(load_mission(write_mission(tmp_path, drones=1, driver="emulator")).map).centre_cm(5)
    track = [[100.0, x, y, 0.0, 0.0], [104.0, x, y, 40.0, 0.0], [106.0, x + 8.0, y - 6.0, 40.0, 0.0]]
    mission = _run(tmp_path, track)
    # The picture is due frame_settle_s (0.5) into the hover: 100 + 4.5 + 0.5 = 105, half way to the last sample.
    (error,) = position_errors(mission, tmp_path)
    assert error.cell == 5 and error.believed_cm == pytest.approx((x, y))
    assert error.true_cm == pytest.approx((x + 4.0, y - 3.0)) and error.error_cm == pytest.approx(5.0)
    summary = error_summary([error])
    assert summary["cells"] == 1 and summary["median_cm"] == summary["max_cm"] == 5.0


def test_a_run_whose_emulator_log_was_cut_short_has_no_truth_and_loses_nothing_else(tmp_path):
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator"))
    (tmp_path / "emulator.json").write_text('{"192.0.2.1": {"drone": 1, "track": [[0.0, 1')
    assert position_errors(mission, tmp_path) == [] and error_summary([]) == {"cells": 0}
