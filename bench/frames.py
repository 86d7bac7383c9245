"""The frame grabber's cost, and djitellopy's ``BackgroundFrameRead`` on the same stream.

One emulated camera (the emulator's ``VideoStream``: H.264 in 1460-byte datagrams at 30 fps,
flying slowly over the paper's map so that every frame differs) streams to a loopback port.
Measured for ``drivers/frames.py: FrameGrabber``: time from a late join to the first frame, CPU
of its thread per second at 30 fps (downward 320x240 and forward 960x720), the age of the
newest frame when asked at random moments, ``stop()``'s duration, and the bytes per frame of the
JPEG that goes on the mesh and of the PNG in the run folder. For ``BackgroundFrameRead``
(``with_queue=True``, as the old ``capture_frame`` used it): how long opening blocks, how old
the frame it hands out is (the queue's length x the frame interval), and whether ``stop()``
ends its thread once the stream has stopped.

Usage: .venv/bin/python bench/frames.py [--seconds S]
"""

from __future__ import annotations

import argparse
import random
import socket
import statistics
import threading
import time

from swarmsense.drivers.camera import StreamSource, VideoStream
from swarmsense.drivers.frames import FrameGrabber
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import camera_scene

EXAMPLE = __file__.rsplit("/", 2)[0] + "/examples/paper.toml"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Camera:
    """A drone drifting at 10 cm/s over the map at 40 cm, streaming to ``port`` while ``sending``."""

    def __init__(self, port: int, downward: bool = True) -> None:
        self.sending = True
        self.began = time.monotonic()
        source = StreamSource(
            destination=lambda: ("127.0.0.1", port),
            fps=lambda: 30.0,
            downward=lambda: downward,
            pose=lambda: (21.0 + (time.monotonic() - self.began) * 10 % 120, 44.0, 40.0, 0.0),
            sending=lambda: self.sending,
        )
        self.stream = VideoStream("127.0.0.2", source, camera_scene(load_mission(EXAMPLE)))

    def __enter__(self) -> Camera:
        self.stream.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stream.stop()


def grabber(seconds: float, downward: bool) -> dict[str, float]:
    port = free_port()
    with Camera(port, downward):
        time.sleep(0.4)  # join mid-GOP, as a grabber started after streamon does
        joined = time.monotonic()
        grab = FrameGrabber(port, "127.0.0.1").start()
        first = grab.wait_after(0.0, 5.0)
        to_first = (first.arrived - joined) if first else float("nan")
        cpu_at, at = grab.stats.cpu_s, time.monotonic()
        ages = []
        end = at + seconds
        while time.monotonic() < end:
            time.sleep(random.uniform(0.05, 0.25))
            latest = grab.latest()
            ages.append(time.monotonic() - latest.arrived)
        cpu = (grab.stats.cpu_s - cpu_at) / (time.monotonic() - at)
        latest = grab.latest()
        jpeg, png = len(latest.jpeg()), len(latest.png())
        began = time.monotonic()
        grab.stop()
        stop_s = time.monotonic() - began
    return {
        "first_frame_s": to_first,
        "cpu_percent": 100 * cpu,
        "age_mean_ms": 1000 * statistics.mean(ages),
        "age_max_ms": 1000 * max(ages),
        "stop_ms": 1000 * stop_s,
        "jpeg_bytes": jpeg,
        "png_bytes": png,
        "frames": grab.stats.frames,
        "before_keyframe": grab.stats.before_keyframe,
    }


def djitellopy_reader(seconds: float) -> dict[str, float | bool]:
    from djitellopy.tello import BackgroundFrameRead

    port = free_port()
    with Camera(port) as camera:
        began = time.monotonic()
        reader = BackgroundFrameRead(None, f"udp://@127.0.0.1:{port}", with_queue=True)  # av.open probes here
        opened = time.monotonic() - began
        reader.start()
        time.sleep(seconds)
        queued = len(reader.frames)
        camera.sending = False  # the stream stops (a drone that lands, a lost link) ...
        time.sleep(0.3)
        reader.stop()  # ... and then the reader is told to stop
        reader.worker.join(3.0)
        alive = reader.worker.is_alive()
    return {"open_s": opened, "queued": queued, "oldest_ms": 1000 * queued / 30.0, "thread_alive_3s_after_stop": alive}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    for label, downward in (("downward 320x240", True), ("forward 960x720", False)):
        r = grabber(args.seconds, downward)
        print(
            f"FrameGrabber, {label} at 30 fps: first frame {r['first_frame_s']:.2f} s after a late join "
            f"({r['before_keyframe']} frames before the keyframe), CPU {r['cpu_percent']:.1f} % of a core, "
            f"newest frame {r['age_mean_ms']:.0f} ms old on average (max {r['age_max_ms']:.0f} ms), "
            f"stop() {r['stop_ms']:.0f} ms; JPEG {r['jpeg_bytes'] / 1000:.1f} kB, PNG {r['png_bytes'] / 1000:.1f} kB"
        )
    d = djitellopy_reader(args.seconds)
    print(
        f"djitellopy BackgroundFrameRead (with_queue): opening blocked {d['open_s']:.2f} s; after {args.seconds:g} s "
        f"{d['queued']} frames queued: the frame it hands out is ~{d['oldest_ms']:.0f} ms old; its thread "
        f"{'is still alive' if d['thread_alive_3s_after_stop'] else 'ended'} 3 s after stop() once the stream stopped"
    )
    print(f"threads left: {[t.name for t in threading.enumerate() if t is not threading.main_thread()]}")


if __name__ == "__main__":
    main()
