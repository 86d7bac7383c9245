"""The frame grabber: one drone's H.264 video, decoded in a thread, only the newest frame kept.

A Tello sends raw H.264 Annex-B in 1460-byte datagrams to the client's video port
(``docs/tello-facts.md``, "Video"). The grabber owns that port's socket and feeds every
datagram to a PyAV ``CodecContext`` parser and decoder; what comes out replaces the previous
frame, stamped with the moment its last datagram arrived. That stamp is what the flight needs:
"the first frame that arrived after the drone settled" is a comparison with it.

Why not djitellopy's ``BackgroundFrameRead``: it opens the stream with ``av.open`` (a probe of
about 50 frames: 1.7 s at 30 fps, and at 5 fps the probe outlasts its own 5 s timeout), its
``with_queue=True`` hands out the *oldest* of up to 32 queued frames (about 1 s old at 30 fps:
the previous cell's picture), and its ``stop()`` can leave the thread blocked in a read without
a timeout. Here a late join decodes from the next keyframe (the parser raises until the first
SPS/PPS; that is counted, not fatal), a lost datagram costs at most the frames up to the next
keyframe (frames the decoder marks corrupt are counted and dropped), a stream that stops just
leaves the last frame ageing, and ``stop()`` ends the thread within one socket timeout and
closes the port.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import av
from av.video.codeccontext import VideoCodecContext

from swarmsense.drivers.frame import Frame

RECEIVE_TIMEOUT_S = 0.1
"""How long the thread blocks in one ``recvfrom``: the bound on ``stop()``."""
RECEIVE_BUFFER = 1 << 20
"""Socket buffer: a forward-camera keyframe is ~60 datagrams; a short stall must not drop it."""


@dataclass
class GrabberStats:
    datagrams: int = 0
    bytes: int = 0
    frames: int = 0
    """Frames decoded and kept (each replacing the one before)."""
    unparsed: int = 0
    """Datagrams the parser refused (garbage, or the tail of a frame a late join came into)."""
    before_keyframe: int = 0
    """Frames that could not decode because the grabber joined after their keyframe (a late join)."""
    undecodable: int = 0
    """Frames that did not decode, or decoded marked corrupt (after a lost datagram): skipped."""
    skipped: int = 0
    """Frames decoded after an undecodable one and before the next keyframe: they may show the
    concealment of what was lost (a stale or smeared patch), so they are not kept either."""
    cpu_s: float = 0.0
    """CPU seconds of the grabber's thread (receiving, parsing, decoding, converting)."""

    def to_json(self) -> dict[str, float | int]:
        return dict(self.__dict__)


class FrameGrabber:
    """Receives and decodes one video stream on ``port`` until ``stop()``; keeps the newest frame."""

    def __init__(self, port: int, host: str = "", name: str = "video") -> None:
        self.name = name
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            self._socket.bind((host, port))
        except OSError:
            self._socket.close()
            raise
        self._socket.settimeout(RECEIVE_TIMEOUT_S)
        self.port = self._socket.getsockname()[1]
        self.stats = GrabberStats()
        self._latest: Frame | None = None
        self._changed = threading.Condition()
        self._stop = threading.Event()
        self._listeners: list[Callable[[Frame], None]] = []
        self._synced = False
        """True once a keyframe decoded: earlier errors are a late join's, not losses."""
        self._clean = False
        """False from a decoding error until the next keyframe."""
        self._thread = threading.Thread(target=self._run, name=f"grabber-{name}", daemon=True)

    def start(self) -> FrameGrabber:
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread (within one receive timeout) and close the port; wakes every waiter."""
        self._stop.set()
        with self._changed:
            self._changed.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        self._socket.close()

    @property
    def running(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    def latest(self) -> Frame | None:
        return self._latest

    def wait_after(self, since: float, timeout: float) -> Frame | None:
        """The first frame that arrived after ``since`` (monotonic), waiting up to ``timeout`` s; else None.

        A frame that arrived at ``since`` or before is never returned, however long the wait.
        """
        deadline = time.monotonic() + timeout
        with self._changed:
            while True:
                frame = self._latest
                if frame is not None and frame.arrived > since:
                    return frame
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set():
                    return None
                self._changed.wait(remaining)

    def listen(self, listener: Callable[[Frame], None]) -> Callable[[], None]:
        """Call ``listener(frame)`` (in the grabber's thread) for every new frame; returns the undo."""
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener) if listener in self._listeners else None

    async def next_after(self, since: float, timeout: float) -> Frame | None:
        """``wait_after`` for the event loop: no thread is held while it waits, and it can be cancelled."""
        loop = asyncio.get_running_loop()
        arrived: asyncio.Future[Frame] = loop.create_future()

        def settle(frame: Frame) -> None:
            if not arrived.done():
                arrived.set_result(frame)

        def offer(frame: Frame) -> None:
            if frame.arrived > since:
                with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                    loop.call_soon_threadsafe(settle, frame)

        undo = self.listen(offer)
        try:
            latest = self._latest
            if latest is not None and latest.arrived > since:
                return latest
            return await asyncio.wait_for(arrived, timeout)
        except TimeoutError:
            return None
        finally:
            undo()

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        codec = av.CodecContext.create("h264", "r")
        codec.thread_count = 1
        buffer = bytearray(2048)
        view = memoryview(buffer)
        started = time.thread_time()
        try:
            while not self._stop.is_set():
                try:
                    size = self._socket.recv_into(buffer)
                except TimeoutError:
                    continue
                except OSError:
                    return  # closed under us
                arrived = time.monotonic()
                self.stats.datagrams += 1
                self.stats.bytes += size
                self._feed(codec, bytes(view[:size]), arrived)
                self.stats.cpu_s = time.thread_time() - started
        finally:
            self.stats.cpu_s = time.thread_time() - started
            with contextlib.suppress(Exception):
                codec.close()  # type: ignore[attr-defined]  # (PyAV has it; its stub does not)

    def _failed(self) -> None:
        if self._synced:
            self.stats.undecodable += 1
            self._clean = False
        else:
            self.stats.before_keyframe += 1

    def _feed(self, codec: VideoCodecContext, data: bytes, arrived: float) -> None:
        try:
            packets = codec.parse(data)
        except av.error.FFmpegError:
            self.stats.unparsed += 1
            return
        for packet in packets:
            try:
                decoded = codec.decode(packet)
            except av.error.FFmpegError:
                self._failed()
                continue
            for picture in decoded:
                if picture.is_corrupt:
                    self._failed()
                    continue
                if picture.key_frame:
                    self._synced = self._clean = True
                if not self._clean:
                    self.stats.skipped += 1
                    continue
                image = picture.to_ndarray(format="gray")
                self.stats.frames += 1
                frame = Frame(image, arrived, self.stats.frames)
                with self._changed:
                    self._latest = frame
                    self._changed.notify_all()
                for listener in list(self._listeners):
                    listener(frame)
