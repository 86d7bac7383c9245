"""What a Tello's downward camera sees of the sensing map: the geometry, with nothing heavy to import.

The emulator's camera renders its frames with it (``drivers.camera``), and the flight's
localisation (``mission.flight.localise``) renders the picture it expects, a little wider, to
find the real frame in it: one function for both, so that the two can never disagree on which
way is up.

The downward camera is grey 320x240; its footprint is centred on the drone, turns with its
heading (the top of the picture is the drone's forward direction) and grows with its height; at
the reference height (the mission's sensing height) it is exactly one cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # (PIL itself when a scene is made: a flight that only needs ``axes`` goes without)
    from PIL import Image

DOWNWARD_SIZE = (320, 240)
FLOOR_GREY = 128
"""Beyond the map the floor is mid-grey."""


@dataclass(frozen=True)
class CameraScene:
    """The sensing map as the downward camera sees it.

    ``image`` is grey (uint8, rows x columns) seen from above and covers exactly
    ``width_cm`` x ``height_cm``: its top-left pixel is the map's corner at (0, ``height_cm``),
    so cell 0's outer corner (0, 0) is its **bottom-left** corner (x to the right, y up).
    ``footprint_cm`` is what the downward camera sees from ``reference_height_cm``.
    """

    image: np.ndarray
    width_cm: float
    height_cm: float
    footprint_cm: tuple[float, float]
    reference_height_cm: float
    picture: Image.Image = field(init=False, repr=False, compare=False)
    """``image`` as a PIL image, made once: every frame is an affine crop of it."""

    def __post_init__(self) -> None:
        from PIL import Image

        object.__setattr__(self, "picture", Image.fromarray(self.image, mode="L"))

    def cm_per_px(self, height_cm: float) -> tuple[float, float]:
        """Centimetres of floor per pixel of a downward frame (across, along) from ``height_cm``."""
        scale = max(height_cm, 1.0) / self.reference_height_cm
        return self.footprint_cm[0] * scale / DOWNWARD_SIZE[0], self.footprint_cm[1] * scale / DOWNWARD_SIZE[1]


def axes(yaw_deg: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The drone's (forward, right) unit vectors in the map frame; yaw 0 faces the map's +y."""
    yaw = math.radians(yaw_deg)
    return (math.sin(yaw), math.cos(yaw)), (math.cos(yaw), -math.sin(yaw))


def render_downward(
    scene: CameraScene, x_cm: float, y_cm: float, height_cm: float, yaw_deg: float, pad_px: int = 0
) -> np.ndarray:
    """The grey picture under a drone at (x, y) and ``height_cm``, heading ``yaw_deg``: 320x240, or
    ``pad_px`` more on every side at the same scale (what a wider camera would see)."""
    width, height = DOWNWARD_SIZE[0] + 2 * pad_px, DOWNWARD_SIZE[1] + 2 * pad_px
    span_x, span_y = scene.cm_per_px(height_cm)
    rows, cols = scene.image.shape
    px_per_cm_x, px_per_cm_y = cols / scene.width_cm, rows / scene.height_cm
    forward, right = axes(yaw_deg)
    # Output pixel (u, v) -> map point -> image pixel, as PIL's affine map (input = A (u, v) + c).
    du_x, du_y = right[0] * span_x, right[1] * span_x  # map cm per +u
    dv_x, dv_y = -forward[0] * span_y, -forward[1] * span_y  # map cm per +v (v grows downwards)
    origin_x = x_cm - du_x * width / 2 - dv_x * height / 2
    origin_y = y_cm - du_y * width / 2 - dv_y * height / 2
    a, b, c = du_x * px_per_cm_x, dv_x * px_per_cm_x, origin_x * px_per_cm_x
    d, e, f = -du_y * px_per_cm_y, -dv_y * px_per_cm_y, (scene.height_cm - origin_y) * px_per_cm_y
    from PIL import Image

    picture = scene.picture.transform(
        (width, height), Image.Transform.AFFINE, (a, b, c, d, e, f), resample=Image.Resampling.BILINEAR,
        fillcolor=FLOOR_GREY,
    )  # fmt: skip
    return np.asarray(picture, dtype=np.uint8)
