"""Traffic on the sensing map: vehicles that move, as the emulated downward camera paints them.

A living map (``[map] traffic``) is a set of vehicles, each a list of timed positions in the map
frame (cm) on the traffic's clock (drone seconds from the mission's first takeoff), straight
between its rows and absent before its first and after its last. ``Vehicles`` holds them as
segments so that "who is where at t" is a few vectorised numpy operations: the camera thread asks
30 times a real second. The mission builds them (``mission.model.traffic``: a trajectory file or
the built-in model); this module only knows where they are and how one looks from above.

``paint`` draws the vehicles in a downward frame with the same geometry that rendered the map
(``drivers.downward``: one function for the map and its traffic), and says how many are in view:
a vehicle is in view when its centre is inside the frame. That is the true count a detector's is
compared with (half of a vehicle showing at an edge: the rule that splits it fairly).

``TrafficClock`` is the fleet's: the traffic starts at the first takeoff of any of its drones (the
scene stands still at its instant 0 until then), so that every drone sees the same street.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from swarmsense.drivers.downward import DOWNWARD_SIZE, CameraScene, axes


@dataclass(frozen=True)
class Vehicles:
    """Vehicles as segments: segment ``k`` moves vehicle ``vehicle[k]`` from (``x0``, ``y0``) at
    ``t0`` to (``x1``, ``y1``) at ``t1``; ``last[k]``: the vehicle's last segment (its end counts)."""

    t0: np.ndarray
    t1: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    x1: np.ndarray
    y1: np.ndarray
    vehicle: np.ndarray
    last: np.ndarray
    shade: np.ndarray
    """Grey level of each vehicle (by vehicle index) as the camera sees its roof."""
    size_cm: tuple[float, float]
    """(length, width) of every vehicle on the map."""
    names: tuple[str, ...] = ()
    """Each vehicle's name (by index): a file's ``vehicle`` column (none for the built-in model's)."""

    @property
    def count(self) -> int:
        return len(self.shade)

    def span_s(self) -> tuple[float, float]:
        """The first and last instant any vehicle is on the map (0, 0 with none)."""
        if len(self.t0) == 0:
            return 0.0, 0.0
        return float(self.t0.min()), float(self.t1.max())

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The vehicles on the map at ``t_s``: positions (n x 2, cm), headings (n, radians from +x)
        and their indices (n)."""
        live = (self.t0 <= t_s) & ((t_s < self.t1) | (self.last & (t_s <= self.t1)))
        t0, t1 = self.t0[live], self.t1[live]
        x0, y0, x1, y1 = self.x0[live], self.y0[live], self.x1[live], self.y1[live]
        length = t1 - t0
        share = np.divide(t_s - t0, length, out=np.zeros_like(t0), where=length > 0)
        xy = np.column_stack((x0 + (x1 - x0) * share, y0 + (y1 - y0) * share))
        return xy, np.arctan2(y1 - y0, x1 - x0), self.vehicle[live]


def frame_points(scene: CameraScene, pose: tuple[float, float, float, float], xy: np.ndarray) -> np.ndarray:
    """Map points (n x 2, cm) as pixel positions (n x 2: column, row) in the downward frame of a
    drone at ``pose`` (x_cm, y_cm, height_cm, yaw_deg): ``render_downward``'s geometry, inverted."""
    x, y, height, yaw = pose
    span_x, span_y = scene.cm_per_px(height)
    forward, right = axes(yaw)
    dx, dy = xy[:, 0] - x, xy[:, 1] - y
    u = DOWNWARD_SIZE[0] / 2 + (dx * right[0] + dy * right[1]) / span_x
    v = DOWNWARD_SIZE[1] / 2 - (dx * forward[0] + dy * forward[1]) / span_y
    return np.column_stack((u, v))


def in_view(scene: CameraScene, pose: tuple[float, float, float, float], vehicles: Vehicles, t_s: float) -> int:
    """How many vehicles have their centre inside the downward frame at ``pose`` and ``t_s``."""
    xy, _, _ = vehicles.at(t_s)
    return _inside(frame_points(scene, pose, xy)).size


def _inside(points: np.ndarray) -> np.ndarray:
    width, height = DOWNWARD_SIZE
    return np.flatnonzero((points[:, 0] >= 0) & (points[:, 0] < width) & (points[:, 1] >= 0) & (points[:, 1] < height))


def paint(
    picture: np.ndarray, scene: CameraScene, pose: tuple[float, float, float, float], vehicles: Vehicles, t_s: float
) -> tuple[np.ndarray, int]:
    """``picture`` (the map under the drone, 320x240) with the vehicles at ``t_s`` drawn on it, and
    how many are in view. A vehicle is a rectangle of its shade along its heading."""
    from PIL import Image, ImageDraw

    xy, heading, index = vehicles.at(t_s)
    if len(xy) == 0:
        return picture, 0
    centres = frame_points(scene, pose, xy)
    reach = math.hypot(*vehicles.size_cm) / min(scene.cm_per_px(pose[2]))  # (a vehicle this far off touches nothing)
    near = np.flatnonzero(
        (centres[:, 0] > -reach) & (centres[:, 0] < DOWNWARD_SIZE[0] + reach)
        & (centres[:, 1] > -reach) & (centres[:, 1] < DOWNWARD_SIZE[1] + reach)
    )  # fmt: skip
    if near.size == 0:
        return picture, 0
    image = Image.fromarray(picture, mode="L")
    draw = ImageDraw.Draw(image)
    for k in near:
        pixels = frame_points(scene, pose, corners(xy[k], float(heading[k]), vehicles.size_cm))
        draw.polygon([(float(u), float(v)) for u, v in pixels], fill=int(vehicles.shade[index[k]]))
    return np.asarray(image, dtype=np.uint8), int(_inside(centres).size)


def corners(centre: np.ndarray, heading: float, size_cm: tuple[float, float]) -> np.ndarray:
    """A vehicle's rectangle on the map (4 x 2, cm): ``size_cm`` (length, width) along ``heading``
    (radians from +x) around ``centre``; the camera and the run folder's strip draw it alike."""
    along = np.array([math.cos(heading), math.sin(heading)])
    across = np.array([-along[1], along[0]])
    length, width = size_cm
    signs = ((1, 1), (1, -1), (-1, -1), (-1, 1))
    return np.array([centre + along * a * length / 2 + across * b * width / 2 for a, b in signs])


@dataclass
class TrafficClock:
    """The fleet's traffic: its vehicles, and the drone instant its clock started (the first takeoff).

    Shared by a fleet's emulated drones; the camera threads read it, the event loop starts it."""

    vehicles: Vehicles
    epoch_s: float | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def took_off(self, drone_s: float) -> None:
        """A drone of the fleet took off at ``drone_s``: the first one starts the traffic."""
        with self._lock:
            if self.epoch_s is None:
                self.epoch_s = drone_s

    def traffic_s(self, drone_s: float) -> float:
        """The traffic's instant at drone time ``drone_s`` (0 until the first takeoff)."""
        epoch = self.epoch_s
        return 0.0 if epoch is None else max(0.0, drone_s - epoch)
