"""Global cost functions, scalings and local costs, computed as the Java EPOS computes them.

Every function takes a batch of candidate responses as the *columns* of ``X`` (shape
``(d, k)``, or one vector of shape ``(d,)``) and returns ``k`` costs. Sums run left to
right as Java's loops do, never in numpy's pairwise order: that is what makes the floats
equal to Java's bit for bit. Columns are the fast layout for that: numpy reduces a
non-contiguous axis sequentially, element by element.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

EPSILON = 1e-10
JAVA_DOUBLE_MIN = 5e-324  # Double.MIN_VALUE: Java's max() starts here, not at -inf.
JAVA_DOUBLE_MAX = 1.7976931348623157e308

GLOBAL_COSTS = ("VAR", "STD", "RSS", "RMSE", "XCORR", "SQR", "SHORTFALL")
"""The Java EPOS's global costs, and ``SHORTFALL``: not the Java's, this project's (see ``make_global_cost``)."""
SCALINGS = ("STD", "MIN-MAX", "UNIT-LENGTH")
LOCAL_COSTS = ("DISC", "INDEX", "PREF")
TARGETLESS = ("VAR", "STD")


class CostConfigError(ValueError):
    """A cost function, scaling or local cost that EPOS does not know."""


def lsum(values: np.ndarray) -> np.ndarray:
    """Left-to-right sum over axis 0 (Java's ``for`` loop order), per column.

    ``sum(axis=0)`` of a C-ordered ``(d, k)`` array with ``k > 1`` accumulates row by row,
    which is sequential per column. Where the reduced axis is the contiguous one (a single
    column, or a transposed view) numpy would sum pairwise, so the array is made C-ordered
    first and vectors take the slower, always-sequential ``cumsum``.
    """
    if values.shape[0] == 0:
        return np.zeros(values.shape[1:])
    if values.ndim == 1 or values.shape[1] == 1:
        return np.cumsum(values, axis=0)[-1]
    return np.ascontiguousarray(values).sum(axis=0)


def mean(values: np.ndarray) -> np.ndarray:
    return lsum(values) / values.shape[0]


def variance(values: np.ndarray) -> np.ndarray:
    """Population variance: ``sum((x - mean)^2) / d``."""
    d = values.shape[0]
    if values.ndim == 2 and values.shape[1] > 1 and values.flags.c_contiguous:  # the hot path
        dev = values - values.sum(axis=0) / d
        return (dev * dev).sum(axis=0) / d
    dev = values - lsum(values) / d
    return lsum(dev * dev) / d


def std(values: np.ndarray) -> np.ndarray:
    return np.sqrt(variance(values))


def scale_std(values: np.ndarray) -> np.ndarray:
    return (values - mean(values)) / (std(values) + EPSILON)


def scale_min_max(values: np.ndarray) -> np.ndarray:
    """``(x - min) / (max - min)`` with Java's quirks: NaN skipped, max starts at Double.MIN_VALUE."""
    low = np.fmin(np.fmin.reduce(values, axis=0), JAVA_DOUBLE_MAX)
    high = np.fmax(np.fmax.reduce(values, axis=0), JAVA_DOUBLE_MIN)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (values - low) / (high - low)


def scale_unit_length(values: np.ndarray) -> np.ndarray:
    return values / (np.sqrt(lsum(values * values)) + EPSILON)


_SCALERS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "STD": scale_std,
    "MIN-MAX": scale_min_max,
    "UNIT-LENGTH": scale_unit_length,
}

BatchCost = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GlobalCost:
    """A global cost function bound to its target (and scaling, for RSS).

    ``batch(X)`` evaluates the ``k`` candidate global responses in the columns of ``X``;
    ``single(x)`` one vector.
    """

    name: str
    scaling: str
    java_compat: bool
    batch: BatchCost

    def single(self, response: np.ndarray) -> float:
        return float(self.batch(np.asarray(response, dtype=np.float64)))


def make_global_cost(
    name: str,
    target: np.ndarray | None = None,
    scaling: str = "STD",
    java_compat: bool = False,
) -> GlobalCost:
    """Build the named global cost function.

    ``java_compat`` reproduces the Java RSS defect: the target is always z-scored, whatever
    ``scaling`` says (only the candidate uses the configured scaling).

    ``SHORTFALL`` is this project's, not the Java's: ``sum max(0, target - x)``, the seconds of
    sensing the requirement lacks (the paper's inefficiency times the total requirement): what
    sensing more than a cell needs does not buy back. The ``epos-shortfall`` method runs it.
    """
    name = name.upper()
    scaling = scaling.upper()
    if name not in GLOBAL_COSTS:
        raise CostConfigError(f"unknown global cost function {name!r}; expected one of {', '.join(GLOBAL_COSTS)}")
    if scaling not in _SCALERS:
        raise CostConfigError(f"unknown scaling {scaling!r}; expected one of {', '.join(SCALINGS)}")
    if name in TARGETLESS:
        fn: BatchCost = variance if name == "VAR" else std
        return GlobalCost(name, scaling, java_compat, fn)
    if target is None:
        raise CostConfigError(f"global cost function {name} needs a target signal")
    y = np.asarray(target, dtype=np.float64)[:, None]
    d = y.shape[0]

    if name == "SHORTFALL":  # (not in the Java EPOS: the paper's inefficiency, unnormalised)

        def fn(x: np.ndarray) -> np.ndarray:
            return lsum(np.maximum(0.0, (y if x.ndim == 2 else y[:, 0]) - x))

    elif name == "SQR":

        def fn(x: np.ndarray) -> np.ndarray:
            diff = x - (y if x.ndim == 2 else y[:, 0])
            return lsum(diff * diff)

    elif name == "RSS":
        scaler = _SCALERS[scaling]
        y_scaled = (scale_std if java_compat else scaler)(y[:, 0])[:, None]

        def fn(x: np.ndarray) -> np.ndarray:
            diff = scaler(x) - (y_scaled if x.ndim == 2 else y_scaled[:, 0])
            return lsum(diff * diff)

    elif name == "RMSE":
        y_mean = float(mean(y[:, 0]))
        y_std = float(std(y[:, 0]))
        y_centred = y - y_mean

        def fn(x: np.ndarray) -> np.ndarray:
            centred = y_centred if x.ndim == 2 else y_centred[:, 0]
            fitted = (std(x) / (y_std + EPSILON)) * centred + mean(x)
            diff = fitted - x
            return np.sqrt(lsum(diff * diff) / d)

    else:  # XCORR
        y_mean = float(mean(y[:, 0]))
        y_std = float(std(y[:, 0]))
        y_centred = y - y_mean

        def fn(x: np.ndarray) -> np.ndarray:
            centred = y_centred if x.ndim == 2 else y_centred[:, 0]
            return -lsum((x - mean(x)) * centred) / (d * std(x) * y_std + EPSILON)

    return GlobalCost(name, scaling, java_compat, fn)


def local_costs(kind: str, scores: np.ndarray) -> np.ndarray:
    """Local cost of each plan: DISC = score, INDEX = 0-based index, PREF = 1 - score."""
    kind = kind.upper()
    scores = np.asarray(scores, dtype=np.float64)
    if kind == "DISC":
        return scores.copy()
    if kind == "INDEX":
        return np.arange(scores.shape[0], dtype=np.float64)
    if kind == "PREF":
        return np.where(np.isnan(scores), 0.0, 1.0 - scores)
    raise CostConfigError(f"unknown local cost function {kind!r}; expected one of {', '.join(LOCAL_COSTS)}")


def unfairness(total: np.ndarray, total_sq: np.ndarray, n: float) -> np.ndarray:
    """``sqrt(D2/n - (D/n)^2)``, the radicand set to 0 below 1e-9 (NaN where it is negative)."""
    diff = total_sq / n - (total / n) * (total / n)
    diff = np.where(np.abs(diff) < 1e-9, 0.0, diff)
    with np.errstate(invalid="ignore"):
        return np.sqrt(diff)
