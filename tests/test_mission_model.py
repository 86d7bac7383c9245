"""The mission file, the energy model, tours and plan generation."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmsense.agents.javafmt import java_double
from swarmsense.mission.cli import main
from swarmsense.mission.model import mission_file
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import MissionError, load_mission, parse_mission
from swarmsense.mission.model.plans import generate_plans
from swarmsense.mission.model.power import induced_velocity, power_model
from swarmsense.mission.model.tour import shortest_tour

PAPER = EXAMPLES / "paper.toml"


def paper_text() -> str:
    return PAPER.read_text(encoding="utf-8")


def test_tello_defaults_reproduce_table_2_of_the_paper() -> None:
    power = power_model(load_mission(PAPER).drone)
    assert round(power.hover_w, 2) == 31.80
    assert round(power.maneuver_w, 2) == 31.92


def test_induced_velocity_is_a_positive_root_of_the_quartic() -> None:
    c, thrust, v, pitch = 0.0811, 1.49, 0.1, 0.48
    x = induced_velocity(thrust, v, pitch, c)
    residual = c * c * x**4 + 2 * c * c * v * math.sin(pitch) * x**3 + (c * v) ** 2 * x**2 - 4 * thrust**2
    assert x > 0 and abs(residual) < 1e-9


def test_fixed_powers_in_the_mission_override_the_model(tmp_path: Path) -> None:
    text = paper_text().replace(
        'model = "tello-edu"', 'model = "tello-edu"\nhover_power_w = 40.0\nmaneuver_power_w = 45.5'
    )
    path = tmp_path / "m.toml"
    path.write_text(text)
    power = power_model(load_mission(path).drone)
    assert (power.hover_w, power.maneuver_w) == (40.0, 45.5)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 15), min_size=1, max_size=6, unique=True), st.integers(0, 15))
def test_held_karp_tour_is_as_short_as_brute_force(cells: list[int], base: int) -> None:
    grid = Grid(4, 4, 168, 118)
    order, length = shortest_tour(base, cells, grid.distance_m)
    assert sorted(order) == sorted(cells)
    stops = [c for c in cells if c != base]
    best = min(
        (
            sum(grid.distance_m(a, b) for a, b in itertools.pairwise([base, *perm, base]))
            for perm in itertools.permutations(stops)
        ),
        default=0.0,
    )
    assert length == pytest.approx(best, abs=1e-12)


def test_plans_are_reproducible_distinct_cells_and_costed_by_the_model() -> None:
    mission = load_mission(PAPER)
    power = power_model(mission.drone)
    required = set(i for i, r in enumerate(mission.requirements()) if r > 0)
    first, again, other = generate_plans(mission, 3), generate_plans(mission, 3), generate_plans(mission, 4)
    assert [p.route for p in first] == [p.route for p in again]
    assert [p.route for p in first] != [p.route for p in other]
    assert len(first) == 16
    for plan in first:
        assert 5 <= len(plan.route) <= 6 and len(set(plan.route)) == len(plan.route)
        assert set(plan.route) <= required
        assert plan.hover.sum() == 13 * len(plan.route)
        expected = power.maneuver_w * plan.distance_m / 0.1 + power.hover_w * plan.hover_s
        assert plan.energy_j == pytest.approx(expected, rel=1e-12)


def test_plans_over_the_usable_battery_are_redrawn(tmp_path: Path) -> None:
    # 256 mAh x 3.8 V x 0.8 = 2802 J usable: 6 cells hover 2481 J plus >= 1.5 m of travel (>479 J) never fit.
    text = paper_text().replace("battery_mah = 1100", "battery_mah = 256").replace("min_cells = 5", "min_cells = 1")
    path = tmp_path / "small.toml"
    path.write_text(text)
    mission = load_mission(path)
    plans = generate_plans(mission, 1)
    assert all(p.energy_j <= mission.drone.usable_energy_j for p in plans)
    assert max(len(p.route) for p in plans) < 6


def test_density_grid_gives_equation_one(tmp_path: Path) -> None:
    (tmp_path / "density.csv").write_text("1,0,0,0\n1,0,1,1\n1,1,1,1\n1,1,1,2\n")
    text = (
        paper_text().split("requirements = [")[0]
        + 'density_file = "density.csv"\ntotal_seconds = 780\n'
        + ("\n[drone]" + paper_text().split("[drone]")[1])
    )
    path = tmp_path / "density.toml"
    path.write_text(text)
    requirements = load_mission(path).requirements()
    assert requirements[15] == pytest.approx(2 / 13 * 780) and requirements[1] == 0
    assert sum(requirements) == pytest.approx(780)


def test_the_density_file_is_read_once_while_it_stays_as_it_is(tmp_path: Path, monkeypatch) -> None:
    """Every telemetry sample carries the requirements; the file is read again only once changed."""
    test_density_grid_gives_equation_one(tmp_path)
    mission = load_mission(tmp_path / "density.toml")
    reads: list[Path] = []
    real = mission_file.read_density_grid
    monkeypatch.setattr(mission_file, "read_density_grid", lambda *a: reads.append(a[0]) or real(*a))
    mission_file._density_grid.cache_clear()
    first = [mission.requirements() for _ in range(20)]
    assert all(r == first[0] for r in first) and len(reads) == 1
    (tmp_path / "density.csv").write_text("1,0,0,0\n1,0,1,1\n1,1,1,1\n1,1,1,12\n")  # (a new size)
    assert mission.requirements()[15] == pytest.approx(12 / 23 * 780) and len(reads) == 2


BAD_MISSIONS = [
    ("missing field", lambda t: t.replace("width_cm = 168\n", ""), "map.width_cm: is missing"),
    ("wrong type", lambda t: t.replace("rows = 4", 'rows = "four"'), "map.rows: Input should be a valid integer"),
    (
        "short requirements",
        lambda t: t.replace("60, 60, 60, 60]", "60, 60, 60]"),
        "map.requirements: 15 values for a 4 x 4 grid",
    ),
    (
        "base outside grid",
        lambda t: t.replace("base_cell = 0", "base_cell = 16"),
        "map.base_cell: 16 is outside the 4 x 4 grid",
    ),
    (
        "impossible battery",
        lambda t: t.replace("battery_mah = 1100", "battery_mah = 100"),
        "drone.battery_mah: 1094 J usable cannot cover",
    ),
    ("unknown field", lambda t: t.replace("rotors = 4", "rotors = 4\nrotor = 4"), "drone.rotor: is not a known field"),
    (
        "duplicate drone",
        lambda t: t.replace("{ id = 2 }", "{ id = 1 }"),
        "fleet.drones: Value error, drone id 1 appears twice",
    ),
    ("bad toml", lambda t: t.replace("[map]", "[map"), "not valid TOML"),
    (
        "cells too small to fly",
        lambda t: t.replace("width_cm = 168", "width_cm = 60"),
        "map.cols: cells of 15.0 x 29.5 cm are too small to fly",
    ),
    (
        "no drone may fly",
        lambda t: t + "\n[execution]\nmax_airborne = 0\n",
        "execution.max_airborne: Input should be greater than or equal to 1",
    ),
    (
        "emulator deviation",
        lambda t: t.replace('driver = "emulator"', 'driver = "emulator"\nemulator = { power_deviation = 2 }'),
        "fleet.emulator.power_deviation: Input should be less than or equal to 0.5",
    ),
]


@pytest.mark.parametrize(("case", "edit", "message"), BAD_MISSIONS, ids=[c for c, _, _ in BAD_MISSIONS])
def test_bad_mission_file_gets_one_line_naming_field_and_problem(tmp_path: Path, capsys, case, edit, message) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(edit(paper_text()))
    assert main(["plan", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert message.replace("Value error, ", "") in err, err
    assert "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_bad_mission_file_exits_2_without_traceback_as_a_process(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(paper_text().replace("base_cell = 0", "base_cell = -1"))
    done = subprocess.run(
        [sys.executable, "-m", "swarmsense", "plan", str(path)], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert done.returncode == 2
    assert "map.base_cell: -1 is outside" in done.stderr and "Traceback" not in done.stderr


def test_parse_mission_rejects_min_cells_above_required_cells() -> None:
    import tomllib

    data = tomllib.loads(paper_text())
    data["plans"]["min_cells"] = 13
    data["plans"]["max_cells"] = 12
    with pytest.raises(MissionError, match="max_cells: 12 is below min_cells 13"):
        parse_mission(data)


@pytest.mark.parametrize(
    ("value", "java"),
    [
        (1.0, "1.0"),
        (0.001, "0.001"),
        (1e-4, "1.0E-4"),
        (1e7, "1.0E7"),
        (123456.789, "123456.789"),
        (-0.0, "-0.0"),
        (4.665001551093229, "4.665001551093229"),
        (1.5e-10, "1.5E-10"),
        (9999999.0, "9999999.0"),
        (float("nan"), "NaN"),
        (-2.5e21, "-2.5E21"),
        (float("inf"), "Infinity"),
    ],
)
def test_java_double_to_string_layout(value: float, java: str) -> None:
    assert java_double(value) == java


def test_effective_mission_toml_round_trips(tmp_path: Path) -> None:
    mission = load_mission(PAPER)
    path = tmp_path / "effective.toml"
    path.write_text(mission.effective_toml())
    again = load_mission(path)
    assert again.requirements() == mission.requirements() and again.fleet.ids == mission.fleet.ids
    assert np.isclose(power_model(again.drone).hover_w, power_model(mission.drone).hover_w)
