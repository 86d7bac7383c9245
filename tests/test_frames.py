"""The frame grabber against the emulator's real H.264 stream over loopback UDP, frames on the
mesh (envelope cap, dashboard, recording) and the mosaic. No processes, no flights: the camera
stream runs as a thread of the test, as it does inside the emulator."""

from __future__ import annotations

import asyncio
import base64
import os
import socket
import threading
import time

import numpy as np
import pytest
from meshkit import write_mission
from PIL import Image
from worlds import LOOPBACK

from swarmsense.drivers.camera import CameraScene, StreamSource, VideoStream, render_downward
from swarmsense.drivers.frame import MAX_FRAME_BYTES, Frame
from swarmsense.drivers.frames import FrameGrabber
from swarmsense.mission.live.dashboard import Dashboard
from swarmsense.mission.live.watch import Recorder
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import camera_scene, cell_crop, sensing_image, write_map_png
from swarmsense.mission.results.mosaic import build_mosaic
from swarmsense.mission.results.records import read_records
from swarmsense.transport.envelope import MAX_BINARY, EnvelopeError, decode, pack
from swarmsense.transport.keys import KeySpace

pytestmark = pytest.mark.xdist_group("frames")  # (the tests share a fixture of this module)


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def world(tmp_path_factory):
    """The test mission's map: (mission, camera scene, 320x240 crops of every cell)."""
    mission = load_mission(write_mission(tmp_path_factory.mktemp("frames"), drones=1, driver="emulator"))
    picture = sensing_image(mission)
    crops = [np.asarray(Image.fromarray(cell_crop(picture, mission, c)).resize((320, 240)), float) for c in range(16)]
    return mission, camera_scene(mission), crops


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def best_cell(image: np.ndarray, crops: list[np.ndarray]) -> int:
    return int(np.argmax([_ncc(image.astype(float), crop) for crop in crops]))


class Camera:
    """The emulator's camera stream, hovering over a cell we choose, sent to ``port`` (optionally lossy)."""

    def __init__(self, mission, scene: CameraScene, port: int, host: str = LOOPBACK) -> None:
        self.grid = Grid.of(mission.map)
        self.height = mission.map.sensing_height_cm
        self.cell = 0
        self.sending = True
        self.source = StreamSource(
            destination=lambda: (LOOPBACK, port),
            fps=lambda: 30.0,
            downward=lambda: True,
            pose=self._pose,
            sending=lambda: self.sending,
        )
        self.stream = VideoStream(host, self.source, scene)

    def _pose(self) -> tuple[float, float, float, float]:
        x, y = self.grid.centre_cm(self.cell)
        return x, y, self.height, 0.0

    def __enter__(self) -> Camera:
        self.stream.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stream.stop()


@pytest.fixture
def grabber():
    grabber = FrameGrabber(0, LOOPBACK, name="test").start()
    yield grabber
    grabber.stop()


def test_a_late_grabber_decodes_from_the_next_keyframe_and_keeps_only_the_newest(world):
    mission, scene, crops = world
    port = _free_port()
    with Camera(mission, scene, port) as camera:
        camera.cell = 6
        time.sleep(0.5)  # the stream is mid-GOP when the grabber joins
        grabber = FrameGrabber(port, LOOPBACK).start()
        try:
            frame = grabber.wait_after(time.monotonic(), 3.0)
            assert frame is not None and frame.image.shape == (240, 320)
            assert best_cell(frame.image, crops) == 6
            time.sleep(0.3)
            latest = grabber.latest()
            assert latest.index == grabber.stats.frames > frame.index  # one kept: the newest
            assert latest.arrived > frame.arrived
        finally:
            grabber.stop()
    stats = grabber.stats
    assert stats.frames >= 8 and stats.undecodable == stats.skipped == 0
    assert stats.before_keyframe > 0  # it joined mid-GOP: the frames before the next keyframe could not decode


def test_the_stale_frame_rule_no_frame_that_arrived_before_the_moment_is_returned(world, grabber):
    """The rule the flight relies on: asked for a frame after a moment, never one from before it."""
    mission, scene, crops = world
    with Camera(mission, scene, grabber.port) as camera:
        camera.cell = 9
        assert grabber.wait_after(time.monotonic(), 3.0) is not None
        camera.cell = 14  # the drone "settled" over another cell
        settled = time.monotonic()
        before = grabber.latest()
        assert before.arrived <= settled
        frame = grabber.wait_after(settled, 1.0)
        assert frame is not None and frame.arrived > settled and frame.index > before.index
        assert best_cell(frame.image, crops) == 14  # not cell 9's picture, which was the newest a moment ago
        # The stream stops: the last frame stays, ageing, but is never the answer for a later moment.
        camera.sending = False
        time.sleep(0.1)
        stopped = time.monotonic()
        last = grabber.latest()
        assert last is not None and last.arrived < stopped
        assert grabber.wait_after(stopped, 0.4) is None
        assert asyncio.run(grabber.next_after(stopped, 0.4)) is None
        assert grabber.latest() is last and grabber.running
        camera.sending = True  # and it comes back
        resumed = time.monotonic()
        again = asyncio.run(grabber.next_after(resumed, 2.0))
        assert again is not None and again.arrived > resumed and best_cell(again.image, crops) == 14


@pytest.mark.slow  # (real timers: real seconds of a stream's silence)
def test_lost_datagrams_and_garbage_are_survived_and_counted(world, grabber):
    mission, scene, crops = world
    garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for size in (1, 50, 1460):
        garbage.sendto(os.urandom(size), (LOOPBACK, grabber.port))
    relay = _LossyRelay(grabber.port, drop_every=9)
    with relay, Camera(mission, scene, relay.port) as camera:
        camera.cell = 11
        time.sleep(2.5)
    stats = grabber.stats
    assert relay.dropped > 5 and stats.datagrams > 20
    assert stats.frames > 10  # decoding went on through the losses
    # The garbage ahead of the stream is absorbed by the parser; the losses are noticed, and the
    # frames decoded from a damaged reference until the next keyframe are not kept.
    assert stats.undecodable > 0 and stats.skipped > 0
    assert best_cell(grabber.latest().image, crops) == 11
    garbage.close()


def test_stop_ends_the_thread_and_frees_the_port_even_while_a_stream_arrives(world):
    mission, scene, _ = world
    port = _free_port()
    grabber = FrameGrabber(port, LOOPBACK).start()
    with Camera(mission, scene, port):
        assert grabber.wait_after(time.monotonic(), 3.0) is not None
        began = time.monotonic()
        grabber.stop()
        assert time.monotonic() - began < 1.0
        assert not grabber.running and not any(t.name == "grabber-video" for t in threading.enumerate())
        again = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        again.bind((LOOPBACK, port))  # the port is free
        again.close()
    began = time.monotonic()
    assert grabber.wait_after(began, 5.0) is None and time.monotonic() - began < 0.5  # stopped: no wait


def test_the_jpeg_for_the_mesh_is_a_few_kb_and_always_within_the_cap(world):
    _, scene, _ = world
    image = render_downward(scene, 60.0, 50.0, 40.0, 0.0)
    jpeg = Frame(image, 0.0, 1).jpeg()
    assert jpeg.startswith(b"\xff\xd8") and 2_000 < len(jpeg) < 20_000
    noise = np.random.default_rng(1).integers(0, 255, (720, 960), dtype=np.uint8)
    assert len(Frame(noise, 0.0, 1).jpeg()) <= MAX_FRAME_BYTES  # quality steps down until it fits


def test_the_envelope_takes_a_frame_and_nothing_bigger_and_the_dashboard_counts_only_jpegs(world):
    _, scene, _ = world
    keys = KeySpace("frames")
    jpeg = Frame(render_downward(scene, 60.0, 50.0, 40.0, 0.0), 0.0, 1).jpeg()
    ok = pack(keys.mission, 1, 0, 3, {"cell": 5, "jpeg": jpeg, "time_s": 12.5})
    assert decode(ok).body["jpeg"] == jpeg
    with pytest.raises(EnvelopeError):
        decode(pack(keys.mission, 1, 0, 3, {"cell": 5, "jpeg": b"\xff\xd8" + bytes(MAX_BINARY)}))
    dashboard = Dashboard(keys.mission)
    dashboard.feed(keys.frame(3), ok)
    dashboard.feed(keys.frame(3), pack(keys.mission, 1, 0, 3, {"cell": 5, "jpeg": b"GIF89a"}))  # not a JPEG
    dashboard.feed(keys.frame(4), pack(keys.mission, 1, 0, 3, {"cell": 5, "jpeg": jpeg}))  # another drone's key
    dashboard.feed(keys.telemetry(3), pack(keys.mission, 1, 0, 3, {"state": "sensing", "frame_age_s": 0.25}))
    view = dashboard.drones[3]
    assert view.frames == 1 and view.last_frame["cell"] == 5 and view.last_frame["jpeg"] == jpeg
    assert dashboard.ignored == 2
    assert "0.2 s (1)" in _text(dashboard, now=view.frame_at)


def test_the_recording_keeps_a_frame_as_base64(tmp_path, world):
    _, scene, _ = world
    keys = KeySpace("frames")
    jpeg = Frame(render_downward(scene, 60.0, 50.0, 40.0, 0.0), 0.0, 1).jpeg()
    recorder = Recorder(tmp_path / "rec.jsonl")
    recorder.add(keys.frame(2), pack(keys.mission, 1, 0, 2, {"cell": 7, "jpeg": jpeg}))
    recorder.close()
    (line,) = read_records(tmp_path / "rec.jsonl")
    assert line["key"] == keys.frame(2) and line["body"]["cell"] == 7
    assert base64.b64decode(line["body"]["jpeg_base64"]) == jpeg


def test_the_mosaic_puts_each_cell_s_latest_frame_in_place_and_marks_the_gaps(tmp_path, world):
    mission, scene, crops = world
    run = tmp_path / "run"
    (run / "frames").mkdir(parents=True)
    write_map_png(mission, run / "map.png")
    grid = Grid.of(mission.map)
    visits = []
    for k, cell in enumerate([4, 6, 7, 9, 10]):
        image = render_downward(scene, *grid.centre_cm(cell), 40.0, 0.0)
        path = run / "frames" / f"run1-cell{cell}.png"
        Image.fromarray(image).save(path)
        visits.append({"cell": cell, "frame": path.relative_to(run).as_posix(), "frame_time": 100.0 + k})
    # An older picture of cell 6 that shows cell 15: the latest one (above) must win.
    wrong = run / "frames" / "old.png"
    Image.fromarray(render_downward(scene, *grid.centre_cm(15), 40.0, 0.0)).save(wrong)
    visits.append({"cell": 6, "frame": "frames/old.png", "frame_time": 50.0})
    visits.append({"cell": 12, "frame": None, "frame_missing": "no frame"})
    mosaic = build_mosaic(run, mission, {"drones": [{"id": 1, "visits": visits}]})
    assert sorted(mosaic.frames) == [4, 6, 7, 9, 10] and mosaic.frames[6] == "frames/run1-cell6.png"
    assert mosaic.missing[12] == "no frame" and mosaic.missing[0] == "not visited" and len(mosaic.missing) == 11
    truth = np.asarray(Image.open(run / "map.png").convert("L"))
    assert mosaic.image.shape == truth.shape
    for cell in mosaic.frames:
        tile = np.asarray(Image.fromarray(cell_crop(mosaic.image, mission, cell)).resize((320, 240)), float)
        assert best_cell(tile, crops) == cell and _ncc(tile, crops[cell]) > 0.7


# ---------------------------------------------------------------------------------------- helpers


def _text(dashboard: Dashboard, now: float) -> str:
    from rich.console import Console

    console = Console(width=160, record=True, file=open(os.devnull, "w"))  # noqa: SIM115
    console.print(dashboard.render(now=now))
    return console.export_text()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((LOOPBACK, 0))
        return probe.getsockname()[1]


class _LossyRelay:
    """Forwards datagrams to ``target``, dropping every ``drop_every``-th (a lossy Wi-Fi link)."""

    def __init__(self, target: int, drop_every: int) -> None:
        self.target = target
        self.drop_every = drop_every
        self.dropped = 0
        self._in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._in.bind((LOOPBACK, 0))
        self._in.settimeout(0.1)
        self.port = self._in.getsockname()[1]
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        count = 0
        while not self._stop.is_set():
            try:
                data = self._in.recv(2048)
            except TimeoutError:
                continue
            count += 1
            if count % self.drop_every == 0:
                self.dropped += 1
                continue
            self._out.sendto(data, (LOOPBACK, self.target))

    def __enter__(self) -> _LossyRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._in.close()
        self._out.close()
