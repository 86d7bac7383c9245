"""The three image operations a fix needs, in numpy: halve, find, refine (``localise.register``).

They were OpenCV's (``pyrDown``, ``matchTemplate``, ``findTransformECC``): 71 MB of a flying
agent process's peak memory (opencv-python 5.1: 207.6 against 136.6 MB), on every drone's edge
device, for three functions of a few dozen lines. Each here is the published method, written for
the sizes a fix has (a 160x120 frame in a view up to 650x610 pixels at half resolution) and
checked against the same cases (``tests/test_localise*``).

* ``halve``: the 5-tap binomial blur (1 4 6 4 1)/16 on both axes, the border mirrored without
  repeating its edge pixel, then every second pixel: the Gaussian pyramid's next level.
* ``best_offset``: the normalised cross-correlation of the frame with every window of the view
  (the frame's zero-mean values against the window's, over both norms), the products by FFT and
  each window's sums from integral images; the offset of the highest score.
* ``refine``: Evangelidis and Psarakis' enhanced correlation coefficient (ECC) maximisation for a
  Euclidean warp (turn and shift), by their closed-form Gauss-Newton step, from a start found
  by ``best_offset``. Its final correlation coefficient is the fix's quality.
"""

from __future__ import annotations

import math

import numpy as np

_TAPS = (1 / 16, 4 / 16, 6 / 16, 4 / 16, 1 / 16)


def halve(image: np.ndarray) -> np.ndarray:
    """``image`` blurred and taken every second pixel (float32): ``ceil(h/2) x ceil(w/2)``."""
    padded = np.pad(np.asarray(image, dtype=np.float32), 2, mode="reflect")
    h, w = padded.shape[0] - 4, padded.shape[1] - 4
    rows = np.zeros((h, padded.shape[1]), dtype=np.float32)
    for k, tap in enumerate(_TAPS):
        rows += np.float32(tap) * padded[k : k + h]
    both = np.zeros((h, w), dtype=np.float32)
    for k, tap in enumerate(_TAPS):
        both += np.float32(tap) * rows[:, k : k + w]
    return np.ascontiguousarray(both[::2, ::2])


def best_offset(view: np.ndarray, frame: np.ndarray) -> tuple[int, int, float]:
    """Where ``frame`` fits ``view`` best: (column, row) of its top-left corner, and the score
    there (the normalised cross-correlation, -1..1; 0 where a window of the view is plain)."""
    view, frame = np.asarray(view, dtype=np.float64), np.asarray(frame, dtype=np.float64)
    h, w = frame.shape
    rows, cols = view.shape[0] - h + 1, view.shape[1] - w + 1
    if rows < 1 or cols < 1:
        raise ValueError(f"a {w}x{h} frame does not fit a {view.shape[1]}x{view.shape[0]} view")
    centred = frame - frame.mean()
    size = (_fast_size(view.shape[0]), _fast_size(view.shape[1]))  # (the view's size suffices: valid windows only)
    spectrum = np.fft.rfft2(view, size) * np.conj(np.fft.rfft2(centred, size))
    products = np.fft.irfft2(spectrum, size)[:rows, :cols]
    sums, squares = _window_sums(view, h, w), _window_sums(view * view, h, w)
    spread = np.maximum(squares - sums * sums / (h * w), 0.0) * float((centred * centred).sum())
    plain = spread <= 1e-9 * max(float(spread.max()), 1.0)
    scores = np.where(plain, 0.0, products / np.sqrt(np.where(plain, 1.0, spread)))
    row, col = np.unravel_index(int(np.argmax(scores)), scores.shape)
    return int(col), int(row), float(scores[row, col])


def _fast_size(n: int) -> int:
    """The least size >= ``n`` with no prime factor above 5: an FFT of 403 x 483 (13 x 31 by 3 x 7 x
    23) took three times as long as one of 405 x 486."""
    size = n
    while True:
        rest = size
        for prime in (2, 3, 5):
            while rest % prime == 0:
                rest //= prime
        if rest == 1:
            return size
        size += 1


def _window_sums(values: np.ndarray, h: int, w: int) -> np.ndarray:
    """The sum of ``values`` over every ``h x w`` window (integral image)."""
    integral = np.zeros((values.shape[0] + 1, values.shape[1] + 1))
    integral[1:, 1:] = values.cumsum(0).cumsum(1)
    return integral[h:, w:] - integral[:-h, w:] - integral[h:, :-w] + integral[:-h, :-w]


SPARSE = 2
"""The refinement uses every ``SPARSE``-th pixel of every ``SPARSE``-th row of the frame."""
STEP_PX = 0.005
"""A step that moves no pixel of the frame further than this ends the refinement (at half
resolution: 0.0013 cm on the map from the sensing height)."""


class NoConvergence(ValueError):
    """The ECC step has no maximum to go to (the frame matches nothing well)."""


def refine(
    frame: np.ndarray, view: np.ndarray, shift: tuple[float, float], iterations: int = 50, eps: float = 1e-5
) -> tuple[float, np.ndarray]:
    """The Euclidean warp (2x3: turn and shift, frame pixels to view pixels) that maximises the
    correlation coefficient of ``frame`` with the warped ``view``, from ``shift``; and that
    coefficient. Raises ``NoConvergence`` where the step has no maximum.

    Each step: the view sampled (bilinear) where the warp puts the frame's pixels, its gradients
    likewise, the Jacobian of the sampled values in (turn, x, y); both images and the Jacobian
    made zero-mean; then the published closed form: with ``G = J^T J``, the scale ``lambda`` that
    makes the step a maximiser, and ``dp = G^-1 J^T (lambda t - i)``. Ends when the coefficient
    changes by less than ``eps``, or after ``iterations`` steps.
    """
    template = np.asarray(frame, dtype=np.float64)
    image = np.asarray(view, dtype=np.float64)
    grad_y, grad_x = np.gradient(image)
    layers = np.stack([image, grad_x, grad_y], axis=-1)  # sampled together: one gather a step
    # Every second pixel of every second row: a quarter of the work, three parameters from 4,800
    # pixels still (the turn and shift agree with those from every pixel to 0.01 pixel).
    ys, xs = np.mgrid[0 : template.shape[0] : SPARSE, 0 : template.shape[1] : SPARSE].astype(np.float64)
    xs, ys, t = xs.ravel(), ys.ravel(), template[::SPARSE, ::SPARSE].ravel()
    if float(t.std()) == 0.0:
        raise NoConvergence("a plain frame")
    turn, tx, ty = 0.0, float(shift[0]), float(shift[1])
    rho = last = -2.0
    for _ in range(iterations):
        c, s = math.cos(turn), math.sin(turn)
        wx, wy = c * xs - s * ys + tx, s * xs + c * ys + ty
        inside = (wx >= 0) & (wy >= 0) & (wx < image.shape[1] - 1) & (wy < image.shape[0] - 1)
        if inside.mean() < 0.5:
            raise NoConvergence("the warp left the view")
        px, py, wx, wy = xs[inside], ys[inside], wx[inside], wy[inside]
        sampled = _bilinear(layers, wx, wy)
        gx, gy = sampled[:, 1], sampled[:, 2]
        jacobian = np.stack([gx * (-s * px - c * py) + gy * (c * px - s * py), gx, gy], axis=1)
        jacobian -= jacobian.mean(axis=0)
        i = sampled[:, 0] - sampled[:, 0].mean()
        tm = t[inside] - t[inside].mean()
        i_norm, tm_norm = math.sqrt(_dot(i, i)), math.sqrt(_dot(tm, tm))
        if i_norm == 0.0 or tm_norm == 0.0:
            raise NoConvergence("a plain view")
        rho = _dot(tm, i) / (i_norm * tm_norm)
        step = _ecc_step(jacobian, tm, i)
        turn, tx, ty = turn + step[0], tx + step[1], ty + step[2]
        # (the frame's far corner moves by at most the turn times its 200 pixels' reach)
        moved = max(abs(step[1]), abs(step[2])) + 200.0 * abs(step[0])
        if abs(rho - last) < eps or moved < STEP_PX:
            break
        last = rho
    c, s = math.cos(turn), math.sin(turn)
    return rho, np.array([[c, -s, tx], [s, c, ty]])


def _ecc_step(jacobian: np.ndarray, t: np.ndarray, i: np.ndarray) -> np.ndarray:
    """The ECC maximiser's parameter step for zero-mean template ``t``, warped image ``i`` and
    Jacobian (one row per pixel)."""
    gram = np.einsum("ni,nj->ij", jacobian, jacobian)
    try:
        gram_inv = np.linalg.inv(gram)
    except np.linalg.LinAlgError:
        raise NoConvergence("a view without gradients") from None
    i_proj, t_proj = np.einsum("ni,n->i", jacobian, i), np.einsum("ni,n->i", jacobian, t)
    i_hess = gram_inv @ i_proj
    numerator = _dot(i, i) - float(i_proj @ i_hess)
    denominator = _dot(t, i) - float(t_proj @ i_hess)
    if denominator <= 0.0:
        raise NoConvergence("no maximum along the step")
    scale = numerator / denominator
    return gram_inv @ np.einsum("ni,n->i", jacobian, scale * t - i)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """A long dot product without BLAS: OpenBLAS's threads, spinning beside a busy host's other
    processes, made each of these 25 times slower (0.2 ms to 5.7 ms beside a CPU hog)."""
    return float(np.einsum("n,n->", a, b))


def _bilinear(layers: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``layers`` (rows x columns x k) at the points (x, y) inside it, bilinear: one row of k a point."""
    width = layers.shape[1]
    flat = layers.reshape(-1, layers.shape[2])
    x0, y0 = x.astype(np.intp), y.astype(np.intp)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    at = y0 * width + x0
    top = np.take(flat, at, axis=0) * (1 - fx) + np.take(flat, at + 1, axis=0) * fx  # (``take``: 5x faster)
    bottom = np.take(flat, at + width, axis=0) * (1 - fx) + np.take(flat, at + width + 1, axis=0) * fx
    return top * (1 - fy) + bottom * fy
