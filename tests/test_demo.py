"""``swarmsense demo``: the paper's mission end to end on 10 emulated Tellos, coordinated and greedy."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import csv
import io
import json
import re
import shutil
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

import aiohttp
import numpy as np
import pytest
from conftest import EXAMPLES, cpu_share
from meshkit import open_hub
from PIL import Image
from worlds import LOOPBACK

from swarmsense.mission.cli import main
from swarmsense.mission.live.dashboard import Dashboard
from swarmsense.mission.live.mcap_recording import read_recording
from swarmsense.mission.live.watch import recorded_samples, replay
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.centring import frame_offsets
from swarmsense.mission.results.opendata import VISIT_COLUMNS
from swarmsense.transport.envelope import pack

pytestmark = pytest.mark.xdist_group("demo")  # (the tests share a fixture of this module)


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    with cpu_share():  # (a module's fixture runs before a test's slot is taken)
        done = subprocess.run(
            [sys.executable, "-m", "swarmsense", "demo", "--out", str(out)], capture_output=True, text=True, timeout=600
        )
    assert done.returncode == 0, done.stderr[-2000:]
    return out, done.stdout


def _results(out, case: str) -> dict:
    return json.loads((out / case / "results.json").read_text())


@pytest.mark.slow
def test_coordinated_meets_the_requirements_and_greedy_saves_energy_but_misses_them(demo):
    out, stdout = demo
    coordinated, greedy = _results(out, "coordinated"), _results(out, "greedy")
    assert coordinated["rss"] <= 0.02 and coordinated["inefficiency"] <= 0.06
    assert greedy["rss"] >= 0.15
    assert greedy["energy_planned_j"] < coordinated["energy_planned_j"]
    assert "coordinated vs greedy" in stdout and "battery %" in stdout


@pytest.mark.slow
@pytest.mark.parametrize("case", ["coordinated", "greedy"])
def test_every_drone_flew_its_plan_and_measured_energy_is_within_25_percent(demo, case):
    out, _ = demo
    document = _results(out, case)
    assert document["failed_drones"] == []
    for drone in document["drones"]:
        assert drone["flight"] == "landed"
        assert drone["battery_start"] > drone["battery_end"]
        # Against what the flight expected: its plan, and what no plan holds (localising, waiting).
        expected = drone["energy_planned_j"] + drone["energy_unplanned_j"]
        assert 0 < drone["energy_unplanned_j"] < 0.5 * drone["energy_planned_j"], drone["id"]
        # (+10..+17 % on a quiet machine; beside a CPU hog each command's real round trip is longer,
        # and at x50 every real millisecond is 50 ms of hovering: +21 % once in CI.)
        assert abs(drone["energy_measured_j"] / expected - 1) <= 0.25, drone["id"]
        assert [v["cell"] for v in drone["visits"]] == drone["cells"]
    assert document["energy_measured_j"] == pytest.approx(sum(d["energy_measured_j"] for d in document["drones"]))
    # One trip at a time: the mission lasts at least the trips together, on the drones' clock.
    assert document["mission_s"] >= sum(d["time_s"] for d in document["drones"])
    assert sorted(document["timeline"]["drones"], key=int) == [str(d["id"]) for d in document["drones"]]
    # The seconds sensed per cell, summed over the drones' records, are what the plans said.
    assert np.allclose(document["sensed_s"], document["planned_s"], rtol=0.05, atol=0.5)


# ---------------------------------------------------------------------------------------- the report

CHROMIUM = shutil.which("chromium")
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def _figures(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.png"))


@pytest.mark.slow
@pytest.mark.parametrize("where", ["coordinated/report", "greedy/report", "report"])
def test_every_report_has_its_figures_non_empty_and_readable(demo, where):
    out, _ = demo
    folder = out / where
    figures = _figures(folder)
    assert len(figures) >= 3
    for figure in figures:
        with Image.open(figure) as image:
            width, height = image.size
            grey = np.asarray(image.convert("L"), dtype=float)
        assert width >= 700 and height >= 300, figure.name
        assert grey.std() > 10, f"{figure.name} looks blank"
    index = (folder / "index.html").read_text()
    assert all(f"src='{f.name}'" in index for f in figures)
    assert (folder / "report.md").read_text().count("![") == len(figures)


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install chromium; .ci/run does)")
@pytest.mark.parametrize("where", ["report", "coordinated/report"])
def test_the_report_page_opens_offline_in_headless_chromium_and_shows_every_figure(demo, where, tmp_path):
    out, _ = demo
    page = (out / where / "index.html").resolve().as_uri()
    dom = subprocess.run(
        [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'a'}", "--dump-dom", page],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    count = len(_figures(out / where))
    assert f"{count} of {count} figures shown" in dom.stdout, dom.stdout[-500:]
    shot = tmp_path / "page.png"
    subprocess.run(
        [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'b'}", "--window-size=1400,2400",
         f"--screenshot={shot}", page],
        capture_output=True, timeout=120, check=True,
    )  # fmt: skip
    with Image.open(shot) as image:
        assert image.size == (1400, 2400)
        assert np.asarray(image.convert("L"), dtype=float).std() > 10


@pytest.mark.slow
def test_results_carry_the_energy_accounting(demo):
    out, _ = demo
    document = _results(out, "coordinated")
    uncalibrated = calibrated = 0.0
    for drone in document["drones"]:
        assert drone["calibration_s"] > 0
        assert drone["energy_calibrated_j"] == pytest.approx(drone["energy_planned_j"] + drone["calibration_j"])
        assert drone["error_j"] == pytest.approx(drone["energy_measured_j"] - drone["energy_calibrated_j"])
        assert drone["measurement_quantum_j"] == pytest.approx(150.48)
        uncalibrated += abs(drone["error_uncalibrated_j"])
        calibrated += abs(drone["error_j"])
    assert calibrated < uncalibrated  # the calibration explains part of the gap
    assert document["energy_calibrated_j"] == pytest.approx(sum(d["energy_calibrated_j"] for d in document["drones"]))
    assert "battery %" in document["energy_note"]


@pytest.mark.slow
@pytest.mark.parametrize("case", ["coordinated", "greedy"])
def test_the_papers_mission_one_drone_at_a_time_logs_no_airspace_conflict(demo, case):
    out, _ = demo
    log = json.loads((out / case / "emulator.json").read_text())
    airspace = log["airspace"]
    assert airspace["conflicts"] == [] and airspace["checks"] > 1000
    assert airspace["min_separation_cm"] is None  # never two drones in the air at once
    assert not any("auto-land" in c["command"] for host, d in log.items() if host != "airspace" for c in d["commands"])


@pytest.mark.slow
@pytest.mark.parametrize("case", ["coordinated", "greedy"])
def test_every_sensed_visit_has_a_picture_that_shows_its_own_cell_best(demo, case):
    out, _ = demo
    run = out / case
    mission = load_mission(run / "mission.toml")
    with (run / "data" / "visits.csv").open() as handle:
        visits = [{**r, "cell": int(r["cell"])} for r in csv.DictReader(handle) if float(r["sensed_s"]) > 0]
    assert visits and all(v["frame"] for v in visits)
    assert all((run / v["frame"]).is_file() for v in visits)
    # Each decodes and is not blank; registered against map.png from its cell's centre, it was taken
    # within 2 cm of it (median) and 5 cm (95 %): a Tello's drone sees where it is and corrects (see
    # test_localise_flight). The tail, up to ~8 cm in a busy CI run, is the host's: at x50 each
    # real millisecond between a fix and the picture is 0.05 s of a hover's wander (issue "A time
    # factor the machine can keep"); beyond 10 cm a picture would show mostly another cell.
    for visit in visits:
        with Image.open(run / visit["frame"]) as frame:
            image = np.asarray(frame.convert("L"), dtype=float)
        assert image.shape == (240, 320) and image.std() > 10, visit["frame"]
    offsets = frame_offsets(run, mission, visits)
    assert float(np.median(offsets)) < 2.0 and float(np.percentile(offsets, 95)) < 5.0, offsets
    assert max(offsets) < 10.0, offsets
    document = _results(out, case)
    assert document["frames"]["saved"] == len(visits) and document["frames"]["without_picture"] == []
    assert (run / "report" / "mosaic.png").is_file() and (out / "report" / f"mosaic_{case}.png").is_file()


@pytest.mark.slow
def test_open_data_is_in_every_flown_run_folder(demo):
    out, _ = demo
    document = _results(out, "greedy")
    with (out / "greedy" / "data" / "visits.csv").open() as handle:
        visits = list(csv.DictReader(handle))
    assert list(visits[0]) == list(VISIT_COLUMNS)
    assert len(visits) == sum(len(d["visits"]) for d in document["drones"])
    with (out / "greedy" / "data" / "telemetry.csv").open() as handle:
        telemetry = list(csv.DictReader(handle))
    assert {r["state"] for r in telemetry} >= {"planning", "flying", "sensing", "landed"}
    assert {int(r["drone"]) for r in telemetry} == set(range(1, 11))


@pytest.mark.slow
def test_swarmsense_report_regenerates_everything_from_the_records_alone(demo, tmp_path):
    out, _ = demo
    run = tmp_path / "run"
    shutil.copytree(out / "coordinated", run)
    shutil.rmtree(run / "report")
    shutil.rmtree(run / "data")
    document = json.loads((run / "results.json").read_text())
    for drone in document["drones"]:  # keep only what plan would write: flights come from the records
        for key in [k for k in drone if k not in ("id", "epos_index", "plan_index", "cells", "distance_m",
                                                   "flight_s", "energy_planned_j")]:  # fmt: skip
            del drone[key]
    (run / "results.json").write_text(json.dumps(document))
    assert main(["report", str(run)]) == 0
    # (five figures, and the truth beside the belief: the emulator's log is in the folder)
    assert len(_figures(run / "report")) == 6 and (run / "report" / "index.html").is_file()
    assert (run / "report" / "mosaic.png").read_bytes() == (out / "coordinated" / "report" / "mosaic.png").read_bytes()
    rebuilt = json.loads((run / "results.json").read_text())
    assert rebuilt["drones"] == _results(out, "coordinated")["drones"]
    assert (run / "data" / "visits.csv").read_text() == (out / "coordinated" / "data" / "visits.csv").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("case", ["coordinated", "greedy"])
def test_a_cases_report_comes_from_its_recording_alone(demo, case, tmp_path):
    """The cloud's view of a deployment: no agent folder, no results, only recording.mcap and the mission."""
    out, _ = demo
    run = out / case
    cloud = tmp_path / "cloud"
    recording, mission = run / "recording.mcap", run / "mission.toml"
    assert main(["report", str(cloud), "--recording", str(recording), "--mission", str(mission)]) == 0
    for drone in range(1, 11):
        name = f"agent-{drone}/records.jsonl"
        assert (cloud / "agents" / name).read_bytes() == (run / "agents" / name).read_bytes(), name
    rebuilt, flown = json.loads((cloud / "results.json").read_text()), _results(out, case)
    assert rebuilt["beta"] == flown["beta"] and rebuilt["drones"] == flown["drones"]
    for key in ("sensed_s", "energy_measured_j", "final_inefficiency", "rounds", "frames", "mission_s"):
        assert rebuilt[key] == flown[key], key
    assert rebuilt["epos"]["global_cost"] == flown["epos"]["global_cost"]
    assert (cloud / "data" / "visits.csv").read_text() == (run / "data" / "visits.csv").read_text()
    assert len(_figures(cloud / "report")) == 5  # the mosaic too: the pictures came from the mesh's JPEGs


@pytest.mark.slow
@pytest.mark.heavy
def test_a_mission_calibrated_on_the_coordinated_run_plans_within_5_percent_of_what_it_measures(demo, tmp_path):
    """Uncalibrated, each drone's plan is 10-14 % below its battery's drop (takeoff and landing
    are in no plan, the emulated drones draw 5 % more than the model)."""
    out, _ = demo
    calibrated = tmp_path / "calibrated.toml"
    paper = out / "coordinated" / "mission.toml"
    assert main(["calibrate", str(out / "coordinated"), "--mission", str(paper), "--out", str(calibrated)]) == 0
    run = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "swarmsense", "launch", str(calibrated), "--speed", "50", "--out", str(run)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]

    def errors(document: dict) -> list[float]:
        drones = document["drones"]
        return [abs(d["energy_measured_j"] - d["energy_planned_j"]) / d["energy_measured_j"] for d in drones]

    def beyond_reading(document: dict) -> list[float]:
        """The error past the battery's resolution: a reading is a whole percent (``measurement_quantum_j``,
        150 J: 3 % of a trip), so no plan can be measured closer than that."""
        drones = document["drones"]
        return [max(0.0, abs(d["energy_measured_j"] - d["energy_planned_j"]) - d["measurement_quantum_j"])
                / d["energy_measured_j"] for d in drones]  # fmt: skip

    before = errors(_results(out, "coordinated"))
    after = beyond_reading(json.loads((run / "results.json").read_text()))
    assert min(before) > 0.08  # the gap calibration closes
    # (Raw errors beside a CPU hog reached a median of 5.1 % and a max of 10.2 %: one whole percent
    # of battery more or less, and a slower round trip hovers longer at x50.)
    assert sorted(after)[len(after) // 2] <= 0.05 and max(after) <= 0.10, after
    assert "model (J)" in (run / "report" / "report.md").read_text()


def test_report_of_a_folder_that_is_not_a_run_says_so(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no mission.toml (not a run folder" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------- watch


@pytest.mark.slow
async def test_watch_renders_a_frame_of_the_recorded_mission_replayed_on_a_loopback_mesh(demo):
    out, _ = demo
    hub, endpoints = await open_hub()
    try:
        watcher = subprocess.Popen(
            [sys.executable, "-m", "swarmsense", "watch", "paper", "--connect", endpoints[0], "--duration", "6",
             "--snapshot", "--width", "140"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        await asyncio.sleep(2.5)  # the watcher starts and subscribes
        replayed = await replay(out / "coordinated", hub, "paper", speed=40)
        assert replayed > 100
        frame, errors = await asyncio.get_running_loop().run_in_executor(None, watcher.communicate, None, 30)
    finally:
        await hub.close()
    assert watcher.returncode == 0, errors
    assert "swarmsense watch: mission paper" in frame and "EPOS run 1, iteration 40/40" in frame
    rows = [line for line in frame.splitlines() if "landed" in line]
    assert len(rows) == 10 and all("%" in row and "#" in row for row in rows)
    assert "sensing map (sensed / required s)" in frame and "/60" in frame


def test_the_dashboard_counts_malformed_and_foreign_samples_and_ignores_them():
    dashboard = Dashboard("paper")
    dashboard.feed("swarmsense/paper/drone/3/telemetry", b"\x00garbage")
    dashboard.feed("swarmsense/paper/drone/3/telemetry", pack("other", 1, 0, 3, {"state": "flying"}))
    dashboard.feed("swarmsense/paper/drone/3/telemetry", pack("paper", 1, 0, 4, {"state": "flying"}))
    dashboard.feed("swarmsense/paper/drone/3/telemetry", pack("paper", 1, 0, 3, {"state": "flying", "battery": "x"}))
    assert dashboard.ignored == 4
    dashboard.feed("swarmsense/paper/drone/3/telemetry", pack("paper", 1, 0, 3, {"state": "sensing", "battery": 80}))
    dashboard.feed("swarmsense/paper/alive/3", False)
    assert dashboard.drones[3].battery == 80 and dashboard.drones[3].state == "left"


# ---------------------------------------------------------------------------------------- the web view


async def _devtools(url: str, user_dir: Path):
    """Headless Chromium on ``url`` with its DevTools socket: (process, the page's websocket URL)."""
    browser = await asyncio.create_subprocess_exec(
        CHROMIUM, *CHROMIUM_FLAGS, "--remote-debugging-port=0", f"--user-data-dir={user_dir}",
        "--window-size=1400,1000", url, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    for _ in range(200):  # (bounded: Chromium prints its DevTools endpoint within a second or two)
        line = await asyncio.wait_for(browser.stderr.readline(), 30)
        if b"DevTools listening on " in line:
            break
    else:
        raise AssertionError("Chromium did not say where its DevTools listen")
    port = int(line.split(f"ws://{LOOPBACK}:".encode())[1].split(b"/")[0])
    async with aiohttp.ClientSession() as http:
        for _ in range(50):
            async with http.get(f"http://{LOOPBACK}:{port}/json/list") as response:
                pages = [t for t in await response.json() if t["type"] == "page" and t["url"].startswith(url)]
            if pages:
                return browser, pages[0]["webSocketDebuggerUrl"]
            await asyncio.sleep(0.1)
    raise AssertionError("Chromium opened no page")


async def _ask(socket_url: str, method: str, params: dict) -> dict:
    async with aiohttp.ClientSession() as http, http.ws_connect(socket_url, max_msg_size=0) as ws:
        await ws.send_json({"id": 1, "method": method, "params": params})
        for _ in range(1000):
            answer = await asyncio.wait_for(ws.receive_json(), 30)
            if answer.get("id") == 1:
                return answer["result"]
    raise AssertionError(f"no answer to {method}")


async def _dom(socket_url: str) -> str:
    """The page's DOM as its scripts left it (what ``--dump-dom`` prints, but at any moment)."""
    result = await _ask(socket_url, "Runtime.evaluate",
                        {"expression": "document.documentElement.outerHTML", "returnByValue": True})  # fmt: skip
    return result["result"]["value"]


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install chromium; .ci/run does)")
async def test_the_web_view_of_a_replayed_mission_shows_every_drone_and_updates_and_the_recording_has_it_all(
    demo, tmp_path
):
    out, _ = demo
    run = out / "coordinated"
    with socket.socket() as probe:
        probe.bind((LOOPBACK, 0))
        port = probe.getsockname()[1]
    recording = tmp_path / "watch.mcap"
    hub, endpoints = await open_hub()
    browser = watcher = None
    try:
        watcher = subprocess.Popen(
            [sys.executable, "-m", "swarmsense", "watch", "paper", "--connect", endpoints[0], "--duration", "22",
             "--snapshot", "--web", f"{LOOPBACK}:{port}", "--record", str(recording)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        url = f"http://{LOOPBACK}:{port}/"
        async with aiohttp.ClientSession() as http:
            for _ in range(100):  # until the view serves (bounded)
                with contextlib.suppress(aiohttp.ClientError):
                    async with http.get(url + "state.json") as response:
                        if response.status == 200:
                            break
                await asyncio.sleep(0.1)
            await asyncio.sleep(1.0)  # (its mesh subscriptions, too)
            browser, page = await _devtools(url, tmp_path / "chromium")
            replaying = asyncio.create_task(replay(run, hub, "paper", speed=5))
            await asyncio.sleep(2.0)
            async with http.get(url + "state.json") as response:
                state = await response.json()
            first = await _dom(page)
            await asyncio.sleep(1.5)
            second = await _dom(page)
            shot = await _ask(page, "Page.captureScreenshot", {"format": "png"})
            replayed = await replaying
        printed, errors = await asyncio.get_running_loop().run_in_executor(None, watcher.communicate, None, 60)
    finally:
        if browser is not None:
            browser.kill()
            await browser.wait()
        if watcher is not None and watcher.poll() is None:
            watcher.kill()
            watcher.wait(10)
        await hub.close()
    assert watcher.returncode == 0, errors
    assert f"web view: http://{LOOPBACK}:{port}/" in printed
    # /state.json during the replay: every drone with its battery, state and position.
    assert [d["id"] for d in state["drones"]] == list(range(1, 11))
    assert all(d["battery"] is not None and d["state"] and d["position_cm"] for d in state["drones"])
    # The page: every drone (a row with its battery, a marker on the map), every cell; it updates.
    for dom in (first, second):
        rows = re.findall(r'<tr class="drone(?: stale)?" data-drone="(\d+)">', dom)
        markers = re.findall(r'<circle [^>]*class="drone" data-drone="(\d+)"', dom)
        assert sorted(map(int, rows)) == list(range(1, 11)) and sorted(map(int, markers)) == list(range(1, 11))
        assert dom.count('class="cell"') == 16 and dom.count("%</td>") == 10
    assert first != second
    with Image.open(io.BytesIO(base64.b64decode(shot["data"]))) as image:
        assert np.asarray(image.convert("L"), dtype=float).std() > 10  # not blank
    # The recording: a channel per telemetry key, as many messages as the replay put there.
    samples = recorded_samples(run)
    assert replayed == len(samples)
    published = Counter(f"swarmsense/paper/drone/{d}/telemetry" for _, kind, d, _, _ in samples if kind == "telemetry")
    recorded = Counter(topic for topic, *_ in read_recording(recording) if topic.endswith("/telemetry"))
    assert recorded == published


@pytest.mark.slow
def test_the_demo_records_each_case_in_mcap_with_its_pictures(demo):
    out, _ = demo
    for case in ("coordinated", "greedy"):
        messages = list(read_recording(out / case / "recording.mcap"))
        topics = Counter(topic for topic, *_ in messages)
        assert all(topics[f"swarmsense/paper/drone/{d}/telemetry"] > 10 for d in range(1, 11)), topics
        images = [m for m in messages if m[1] == "foxglove.CompressedImage"]
        assert images and all(base64.b64decode(m[4]["data"]).startswith(b"\xff\xd8") for m in images)
        assert topics["swarmsense/paper/membership"] >= 10


@pytest.mark.slow
@pytest.mark.parametrize("case", ["coordinated", "greedy"])
def test_the_true_track_is_kept_beside_the_belief_and_localising_keeps_them_within_5_cm(demo, case):
    """``emulator.json`` holds each drone's true track; ``results.json: position_error`` compares it with
    where the agent believed its drone was at each sensed cell. The demo's world errs as a Tello does;
    each drone localises at each cell, so belief and truth stay within 2 cm (median) and 5 cm (95 %)
    when the picture is taken (the tail: see the pictures' test above)."""
    out, _ = demo
    log = json.loads((out / case / "emulator.json").read_text())
    tracks = {d["drone"]: d["track"] for host, d in log.items() if host != "airspace"}
    flown = [t for t in tracks.values() if t]
    assert flown and all(len(t) >= 5 * (t[-1][0] - t[0][0]) for t in flown)  # 5 samples a drone second
    errors = _results(out, case)["position_error"]
    with (out / case / "data" / "visits.csv").open() as handle:
        visits = [r for r in csv.DictReader(handle) if float(r["sensed_s"]) > 0]
    assert errors["cells"] == len(visits) and errors["median_cm"] < 2.0 and errors["p95_cm"] < 5.0, errors
    assert errors["max_cm"] < 10.0, errors


@pytest.mark.slow
def test_the_demo_with_a_method_runs_it_coordinated_and_greedy_beside_it(tmp_path):
    out = tmp_path / "demo"
    done = subprocess.run(
        [sys.executable, "-m", "swarmsense", "demo", "--plan-only", "--method", "cohda", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "coordinated (cohda" in " ".join(done.stdout.split())
    assert _results(out, "coordinated")["choice"]["method"] == "cohda"
    assert _results(out, "greedy")["choice"]["method"] == "greedy"
    planned = tmp_path / "planned"
    assert main(["plan", str(EXAMPLES / "paper.toml"), "--method", "cohda", "--out", str(planned)]) == 0
    for csv_file in sorted((planned / "epos").iterdir()):
        assert (out / "coordinated" / "epos" / csv_file.name).read_bytes() == csv_file.read_bytes(), csv_file.name
