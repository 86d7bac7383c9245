"""EPOS messages on the mesh: ``Up``/``Down`` <-> envelope bodies, validated with pydantic.

Responses travel as raw little-endian float64 bytes: exact to the bit (the property that ties
the mesh to the in-memory bus) and ten times smaller and faster than a list of floats. One
DOWN message per parent and iteration carries the approval of every child, so a parent's
feedback is published once on its own key whatever its number of children.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from swarmsense.agents.messages import Down, Up
from swarmsense.transport.envelope import MAX_ID, Envelope, Rejected, WireModel, validate

_F8 = np.dtype("<f8")


class WireError(Rejected):
    """A body that is not a valid EPOS message of this mission."""


class _Body(WireModel):
    response: bytes
    cost_sum: float
    cost_sum_sq: float


class UpBody(_Body):
    subtree_size: int = Field(ge=1, le=MAX_ID)


class DownBody(_Body):
    num_agents: int = Field(ge=1, le=MAX_ID)
    approved: dict[int, bool]


def _vector(raw: bytes, dim: int) -> np.ndarray:
    if len(raw) != dim * 8:
        raise WireError("invalid-body", f"response has {len(raw)} bytes, expected {dim * 8} ({dim} float64)")
    vector = np.frombuffer(raw, dtype=_F8)
    if not np.isfinite(vector).all():
        raise WireError("invalid-body", "response holds a non-finite value")
    return vector


def _check_sums(body: _Body) -> None:
    if not (math.isfinite(body.cost_sum) and math.isfinite(body.cost_sum_sq)):
        raise WireError("invalid-body", "cost sums must be finite")


def up_body(msg: Up) -> dict:
    return {
        "response": msg.response.astype(_F8, copy=False).tobytes(),
        "cost_sum": float(msg.cost_sum),
        "cost_sum_sq": float(msg.cost_sum_sq),
        "subtree_size": int(msg.subtree_size),
    }


def down_body(messages: list[tuple[int, Down]]) -> dict:
    """One body for a parent's DOWNs of one iteration (``(child, Down)`` pairs, same values)."""
    first = messages[0][1]
    return {
        "response": first.response.astype(_F8, copy=False).tobytes(),
        "cost_sum": float(first.cost_sum),
        "cost_sum_sq": float(first.cost_sum_sq),
        "num_agents": int(first.num_agents),
        "approved": {int(child): bool(msg.approved) for child, msg in messages},
    }


def parse_up(envelope: Envelope, dim: int) -> Up:
    body = validate(UpBody, envelope.body, WireError, "invalid-body")
    _check_sums(body)
    vector = _vector(body.response, dim)
    return Up(envelope.iteration, envelope.sender, vector, body.cost_sum, body.cost_sum_sq, body.subtree_size)


def parse_down(envelope: Envelope, dim: int) -> tuple[Down, dict[int, bool]]:
    """The DOWN (with ``approved`` to fill per child) and the per-child approvals."""
    body = validate(DownBody, envelope.body, WireError, "invalid-body")
    _check_sums(body)
    vector = _vector(body.response, dim)
    down = Down(envelope.iteration, envelope.sender, vector, body.cost_sum, body.cost_sum_sq, body.num_agents, False)
    return down, body.approved
