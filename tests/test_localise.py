"""Where a drone really is, from one downward frame and the map (``mission.flight.localise``)."""

from __future__ import annotations

import numpy as np
import pytest
from meshkit import write_mission

from swarmsense.drivers.downward import render_downward
from swarmsense.mission.flight.localise import (
    BUMP_CM,
    MAX_SEARCH_CM,
    SEARCH_CM,
    Correction,
    Fix,
    correction,
    register,
    search_window,
)
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import camera_scene

pytestmark = pytest.mark.xdist_group("localise")  # (the tests share a fixture of this module)


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def scene_and_grid(tmp_path_factory):
    mission = load_mission(write_mission(tmp_path_factory.mktemp("map"), drones=1, driver="emulator"))
    return camera_scene(mission), Grid.of(mission.map)


def _noisy(frame: np.ndarray, seed: int) -> np.ndarray:
    """A frame as the video gives it: softer, and grainy."""
    rng = np.random.default_rng(seed)
    blurred = (frame[:-2, :].astype(float) + frame[1:-1, :] + frame[2:, :]) / 3.0
    out = np.vstack([frame[:1], blurred, frame[-1:]]) + rng.normal(0.0, 3.0, frame.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


@pytest.mark.parametrize(("dx", "dy", "turn", "height"), [(6.0, -4.0, 0.0, 40.0), (-11.0, 9.5, 2.5, 41.0),
                                                          (0.3, 0.2, -1.0, 39.0), (15.0, 3.0, 0.0, 40.0)])  # fmt: skip
def test_a_frame_taken_off_the_cell_says_how_far_off_and_how_turned(scene_and_grid, dx, dy, turn, height):
    scene, grid = scene_and_grid
    for seed, cell in enumerate((5, 10, 3)):
        x, y = grid.centre_cm(cell)
        frame = _noisy(render_downward(scene, x + dx, y + dy, height, turn), seed)
        fix = register(frame, scene, (x, y), 0.0, height)
        assert fix.registered and fix.quality > 0.8, fix
        assert fix.x_cm == pytest.approx(x + dx, abs=0.5) and fix.y_cm == pytest.approx(y + dy, abs=0.5)
        assert fix.yaw_deg == pytest.approx(turn, abs=0.3)
        assert fix.offset_cm == pytest.approx(np.hypot(dx, dy), abs=0.5)


def test_a_plain_floor_or_a_place_beyond_the_search_gives_no_fix(scene_and_grid):
    scene, grid = scene_and_grid
    x, y = grid.centre_cm(5)
    plain = register(np.full((240, 320), 128, dtype=np.uint8), scene, (x, y), 0.0, 40.0)
    assert not plain.registered and plain.reason == "plain" and plain.position is None
    far = register(_noisy(render_downward(scene, x + 60.0, y + 40.0, 40.0, 0.0), 1), scene, (x, y), 0.0, 40.0)
    assert not far.registered and far.reason == "no match"
    wrong = register(np.zeros((100, 100), dtype=np.uint8), scene, (x, y), 0.0, 40.0)
    assert not wrong.registered and "not a downward frame" in (wrong.reason or "")
    assert SEARCH_CM < 60.0


def test_a_drone_far_off_after_a_long_hold_is_found_by_a_window_as_wide_as_its_uncertainty(scene_and_grid):
    """Held 40 s unfixed, a drone drifted 21.6 cm; a fixed 20 cm window lost it (its right match
    rejected as too far), and every fix after it failed: it flew on 40 cm off its claims."""
    scene, grid = scene_and_grid
    x, y = grid.centre_cm(5)
    frame = _noisy(render_downward(scene, x + 22.0, y - 15.0, 40.0, 0.0), 4)  # 26.6 cm off
    narrow = register(frame, scene, (x, y), 0.0, 40.0)
    assert not narrow.registered and narrow.reason == "no match"
    wide = register(frame, scene, (x, y), 0.0, 40.0, search_window(25.0))
    assert (
        wide.registered
        and wide.x_cm == pytest.approx(x + 22.0, abs=0.5)
        and wide.y_cm == pytest.approx(y - 15.0, abs=0.5)
    )
    assert search_window(0.0) == SEARCH_CM and search_window(25.0) == 30.0 and search_window(500.0) == MAX_SEARCH_CM


def test_the_correction_flies_back_in_the_drones_own_frame_with_a_bump_when_too_small_for_a_go():
    # 5 cm right of the target (+x) and 3 cm short of it (-y), heading 0: left 5, forward 3, a bump up.
    fix = Fix(True, 105.0, 97.0, 0.0, 0.95, 5.8)
    assert correction(fix, (100.0, 100.0), 2.0) == Correction(3, 5, BUMP_CM)
    assert correction(fix, (100.0, 100.0), 6.0) == Correction(0, 0, 0)  # within the tolerance
    assert not correction(Fix(False, reason="plain"), (100.0, 100.0), 2.0).moves
    # Heading 90 (facing +x): the map's -x is the drone's back, its +y the drone's left.
    turned = Fix(True, 105.0, 97.0, 90.0, 0.95, 5.8)
    assert correction(turned, (100.0, 100.0), 2.0) == Correction(-5, 3, BUMP_CM)


async def test_a_frame_late_past_the_first_wait_is_looked_for_once_more(tmp_path):
    """A late or lost frame costs a second wait, not the fix: on dead reckoning a CI run at x50
    sensed a cell 10 cm off its centre (its picture said so)."""
    from swarmsense.drivers.fake import FakeDrone, FakePower
    from swarmsense.drivers.frame import Frame
    from swarmsense.mission.flight.localiser import Localiser

    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator"))
    scene, grid = camera_scene(mission), Grid.of(mission.map)
    x, y = grid.centre_cm(5)
    picture = Frame(_noisy(render_downward(scene, x + 7.0, y - 3.0, 40.0, 0.0), 3), arrived=0.0, index=1)
    at_40_cm = [0.0, 0.0, 30.0]  # (its ToF reads 10 cm more)
    late = FakeDrone(FakePower(30.0, 30.0, 10_000.0), position_cm=list(at_40_cm), frames=[None, picture])
    localiser = Localiser(mission)
    fix = await localiser.look(late, (x, y), settled=0.0, timeout=0.01, again_s=0.01)
    assert fix.registered and fix.x_cm == pytest.approx(x + 7.0, abs=0.5) and localiser.relooks == 1
    # Without the second look, the same late frame leaves the drone unfixed.
    gone = FakeDrone(FakePower(30.0, 30.0, 10_000.0), position_cm=list(at_40_cm), frames=[None, picture])
    unfixed = await Localiser(mission).look(gone, (x, y), settled=0.0, timeout=0.01)
    assert not unfixed.registered and unfixed.reason == "no frame"
    assert localiser.registered == 1 and localiser.failed == 0  # one look, counted once
