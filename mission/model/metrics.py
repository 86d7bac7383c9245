"""Mission-level figures of merit, as the paper defines them."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from swarmsense.agents.costs import make_global_cost


def rss(sensed: Sequence[float] | np.ndarray, required: Sequence[float] | np.ndarray) -> float:
    """Residual sum of squares between the unit-length scaled sensed and required vectors."""
    cost = make_global_cost("RSS", np.asarray(required, dtype=np.float64), "UNIT-LENGTH", java_compat=False)
    return cost.single(np.asarray(sensed, dtype=np.float64))


def inefficiency(sensed: Sequence[float] | np.ndarray, required: Sequence[float] | np.ndarray) -> float:
    """``sum max(0, required - sensed) / sum required``: the share of the requirement not sensed."""
    need = np.asarray(required, dtype=np.float64)
    got = np.asarray(sensed, dtype=np.float64)
    total = float(need.sum())
    return float(np.maximum(0.0, need - got).sum() / total) if total > 0 else 0.0
