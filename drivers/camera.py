"""The emulated Tello's cameras: what they see, and the H.264 stream a Tello sends.

What a Tello sends after ``streamon`` (``docs/tello-facts.md``, "Video"): raw H.264 Annex-B to
the client's video port, cut into 1460-byte datagrams (a shorter one ends a frame; a frame that
is an exact multiple of 1460 bytes gets a trailing zero byte so that the rule holds), 30 fps
(or the ``setfps`` rate), SPS/PPS repeated with every keyframe (one every 30 frames) so that a
receiver that joins late decodes from the next one, and an access unit delimiter after each
frame so that a parser emits it at once.

The forward camera (default) is 960x720; the downward one (``downvision 1``) is grey 320x240 and
shows the part of the sensing-map image under the drone (``drivers.downward``: the geometry,
which the flight's localisation shares), with the map's traffic on it where it has some
(``drivers.vehicles``): then every frame is drawn afresh, at the instant it shows, and the stream
keeps how many vehicles were in view from which drone instant on (``seen``: the truth a drone's
count is compared with).

A stream runs in its own thread, in real time (it is the link's), off the event loop. It reads
the drone's pose as the emulator updates it; it never writes to the drone.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction

import av
import numpy as np
from av.video.codeccontext import VideoCodecContext

from swarmsense.drivers.downward import DOWNWARD_SIZE, FLOOR_GREY, CameraScene, render_downward
from swarmsense.drivers.vehicles import TrafficClock, paint

__all__ = ["CameraScene", "StreamSource", "VideoStream", "render_downward", "render_forward"]

DATAGRAM = 1460
AUD = b"\x00\x00\x00\x01\x09\xf0"
"""Access unit delimiter: appended after each frame so that a receiver's parser emits it at once."""
FORWARD_SIZE = (960, 720)
GOP = 30
X264_OPTIONS = {
    "preset": "ultrafast",
    "tune": "zerolatency",
    "crf": "28",
    "x264-params": f"keyint={GOP}:min-keyint={GOP}:scenecut=0:repeat-headers=1:bframes=0",
}


@dataclass
class StreamStats:
    frames: int = 0
    keyframes: int = 0
    datagrams: int = 0
    bytes: int = 0
    busy_s: float = 0.0
    """Seconds spent rendering, encoding and sending (the stream's CPU, roughly)."""
    send_errors: int = 0

    @property
    def ms_per_frame(self) -> float:
        return 1000 * self.busy_s / self.frames if self.frames else 0.0


def render_forward(yaw_deg: float, height_cm: float) -> np.ndarray:
    """The forward camera: a plain grey room whose horizon moves with height and heading (960x720)."""
    width, height = FORWARD_SIZE
    horizon = int(height * (0.5 + min(height_cm, 300) / 1200))
    shift = int(yaw_deg * 4) % width
    picture = np.full((height, width), 96, dtype=np.uint8)
    picture[:horizon] = 170
    stripes = (np.arange(width) + shift) % 240 < 8
    picture[horizon:, stripes] = 60
    return picture


def _yuv420(grey: np.ndarray) -> av.VideoFrame:
    rows, cols = grey.shape
    chroma = np.full((rows // 2, cols), 128, dtype=np.uint8)  # U and V planes, each (rows/2, cols/2), stacked
    return av.VideoFrame.from_ndarray(np.concatenate([grey, chroma]), format="yuv420p")


def h264_round_trip(pictures: list[np.ndarray]) -> list[np.ndarray]:
    """Grey 320x240 pictures as a receiver decodes them from this stream's H.264 (its encoder's
    settings, one frame after another): what a detector or a registration is tested against."""
    encoder = av.CodecContext.create("libx264", "w")
    encoder.width, encoder.height = DOWNWARD_SIZE
    encoder.pix_fmt = "yuv420p"
    encoder.time_base, encoder.framerate = Fraction(1, 30), Fraction(30)
    encoder.options = dict(X264_OPTIONS)
    decoder = av.CodecContext.create("h264", "r")
    decoded: list[np.ndarray] = []
    for index, picture in enumerate([*pictures, None]):
        frame = None
        if picture is not None:
            frame = _yuv420(picture)
            frame.pts = index
        for packet in encoder.encode(frame):
            decoded += [f.to_ndarray()[: DOWNWARD_SIZE[1]] for f in decoder.decode(packet)]
    return decoded


def datagrams(payload: bytes) -> list[bytes]:
    """One frame's Annex-B bytes as a Tello sends them: 1460-byte datagrams, the last one shorter."""
    if len(payload) % DATAGRAM == 0:
        payload += b"\x00"  # a trailing zero is legal in Annex-B and keeps "a short datagram ends a frame"
    return [payload[i : i + DATAGRAM] for i in range(0, len(payload), DATAGRAM)]


@dataclass
class StreamSource:
    """What a stream needs from its drone, as callables (the emulator's state, read live)."""

    destination: Callable[[], tuple[str, int] | None]
    fps: Callable[[], float]
    downward: Callable[[], bool]
    pose: Callable[[], tuple[float, float, float, float]]
    """(x_cm, y_cm, height_cm, yaw_deg) in the map frame."""
    sending: Callable[[], bool] = field(default=lambda: True)
    """False while the stream is lost (the ``video-loss`` fault): frames are made but not sent."""
    drone_s: Callable[[], float] = field(default=lambda: 0.0)
    """The drone's clock now: when a frame is made (the ``seen`` log's time)."""
    shown_s: Callable[[], float] = field(default=lambda: 0.0)
    """The drone instant the picture shows (``drone_s`` less the video's latency): the traffic's."""


class VideoStream:
    """One drone's camera stream: a thread that renders, encodes and sends until ``stop()``."""

    def __init__(
        self, source_host: str, source: StreamSource, scene: CameraScene | None, traffic: TrafficClock | None = None
    ) -> None:
        self.source = source
        self.scene = scene
        self.traffic = traffic
        self.seen: list[tuple[float, int]] = []
        """(drone s, vehicles in view) from each downward frame on whose count differs from the one before."""
        self.stats = StreamStats()
        self._stop = threading.Event()
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind((source_host, 0))  # from the drone's address, as a Tello's stream comes
        self._thread = threading.Thread(target=self._run, name=f"video-{source_host}", daemon=True)
        self._last_key: tuple | None = None
        self._last_frame: av.VideoFrame | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        self._socket.close()

    @property
    def running(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    def _encoder(self, size: tuple[int, int], fps: float) -> VideoCodecContext:
        codec = av.CodecContext.create("libx264", "w")
        codec.width, codec.height = size
        codec.pix_fmt = "yuv420p"
        codec.time_base = Fraction(1, max(1, round(fps)))
        codec.framerate = Fraction(max(1, round(fps)))
        codec.gop_size = GOP
        codec.max_b_frames = 0
        codec.thread_count = 1
        codec.options = dict(X264_OPTIONS)
        return codec

    def _frame(self, downward: bool) -> av.VideoFrame:
        """This instant's picture as a frame; the last one again if the drone has not moved (cheap)."""
        x, y, height, yaw = self.source.pose()
        key: tuple = (downward, round(x, 1), round(y, 1), round(height, 1), round(yaw, 1))
        moving = downward and self.scene is not None and self.traffic is not None
        if moving:
            assert self.traffic is not None
            key = (*key, self.traffic.traffic_s(self.source.shown_s()))
        if key != self._last_key:
            if moving:
                assert self.scene is not None and self.traffic is not None
                picture = render_downward(self.scene, x, y, height, yaw)
                picture, count = paint(picture, self.scene, (x, y, height, yaw), self.traffic.vehicles, key[-1])
                if not self.seen or self.seen[-1][1] != count:
                    self.seen.append((round(self.source.drone_s(), 4), count))
            elif downward and self.scene is not None:
                picture = render_downward(self.scene, x, y, height, yaw)
            elif downward:
                picture = np.full(DOWNWARD_SIZE[::-1], FLOOR_GREY, dtype=np.uint8)
            else:
                picture = render_forward(yaw, height)
            self._last_frame, self._last_key = _yuv420(picture), key
        assert self._last_frame is not None
        return self._last_frame

    def _run(self) -> None:
        codec: VideoCodecContext | None = None
        shape: tuple[bool, int] | None = None
        index = 0
        next_at = time.monotonic()
        while not self._stop.is_set():
            fps = max(1.0, self.source.fps())
            downward = self.source.downward()
            if shape != (downward, round(fps)):  # a new camera or rate: a new stream (SPS, PPS, IDR)
                codec = self._encoder(DOWNWARD_SIZE if downward else FORWARD_SIZE, fps)
                shape, index = (downward, round(fps)), 0
            began = time.monotonic()
            frame = self._frame(downward)
            frame.pts = index
            assert codec is not None  # (made on the first pass: shape starts as None)
            payload = b"".join(bytes(packet) for packet in codec.encode(frame))
            if payload:
                if index % GOP == 0:
                    self.stats.keyframes += 1
                self._send(payload + AUD)
            self.stats.frames += 1
            self.stats.busy_s += time.monotonic() - began
            index += 1
            next_at += 1.0 / fps
            delay = next_at - time.monotonic()
            if delay < -1.0:  # far behind (a stall): start afresh rather than burst
                next_at = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)

    def _send(self, payload: bytes) -> None:
        destination = self.source.destination()
        if destination is None or not self.source.sending():
            return
        for chunk in datagrams(payload):
            try:
                self._socket.sendto(chunk, destination)
            except OSError:  # a client that vanished (port unreachable), a full buffer: the next frame tries again
                self.stats.send_errors += 1
                return
            self.stats.datagrams += 1
            self.stats.bytes += len(chunk)
