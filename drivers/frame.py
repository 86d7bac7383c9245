"""One decoded video frame, and the cap on its size on the mesh: nothing heavy to import.

The flight, the mission model and the views name ``Frame`` without decoding video; PyAV (the
grabber, ``drivers.frames``) is imported only where a stream is received, and Pillow only when
a frame is compressed.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # (an annotation only: who makes a frame has numpy already)
    import numpy as np

MAX_FRAME_BYTES = 60 * 1024
"""The largest JPEG a frame may be on the mesh (a 320x240 grey frame is 5-10 kB at quality 75),
below the envelope's 64 kB cap on a binary field (``transport/envelope.py: MAX_BINARY``)."""


@dataclass(frozen=True)
class Frame:
    """One decoded picture: grey, rows x columns, and when its last datagram arrived."""

    image: np.ndarray
    arrived: float
    """``time.monotonic()`` on arrival (this host's clock)."""
    index: int
    """1 for the first frame the grabber decoded, then counting up."""

    def png(self) -> bytes:
        from PIL import Image  # (only a frame that is kept needs Pillow)

        buffer = io.BytesIO()
        Image.fromarray(self.image, mode="L").save(buffer, format="PNG")
        return buffer.getvalue()

    def jpeg(self, quality: int = 75, limit: int = MAX_FRAME_BYTES) -> bytes:
        """JPEG-compressed, at ``quality``; lower quality, then half the size, until it fits in ``limit``.

        A downward frame is 5-10 kB at 75; only a forward-camera frame full of fine detail needs
        the steps down (the cap holds for any picture: the mesh refuses anything bigger).
        """
        from PIL import Image

        picture = Image.fromarray(self.image, mode="L")
        step = quality
        while True:
            buffer = io.BytesIO()
            picture.save(buffer, format="JPEG", quality=step)
            data = buffer.getvalue()
            if len(data) <= limit:
                return data
            if step > 20:
                step -= 20
            else:
                picture = picture.resize((max(1, picture.width // 2), max(1, picture.height // 2)))
                step = quality
