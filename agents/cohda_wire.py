"""COHDA's step publications on the mesh: ``Publication`` <-> envelope bodies, validated with pydantic.

The step is the envelope's ``iteration`` and the sender its ``sender``. A message carries every
choice its sender knows with the plan itself (COHDA's agents know no plan set but their own): the
hover seconds as raw little-endian float64 bytes, exact to the bit like EPOS's responses, so the
mesh computes what the one-process run computes.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from swarmsense.agents.cohda import Best, Heard, Message, Publication
from swarmsense.transport.envelope import MAX_ID, MAX_PAYLOAD, Envelope, Rejected, WireModel, validate

_F8 = np.dtype("<f8")


class CohdaWireError(Rejected):
    """A body that is not a valid COHDA publication of this round."""


class _Best(WireModel):
    selection: list[tuple[int, int]]
    shortfall: float
    energy: float
    finder: int = Field(ge=0, le=MAX_ID)


class _Message(WireModel):
    known: list[tuple[int, int, int, bytes, float]]
    """(agent, plan, counter, hover seconds as float64 bytes, energy J) per known agent."""
    best: _Best


class PublicationBody(WireModel):
    latest: int = Field(ge=-1, le=MAX_ID)
    message: _Message | None


def message_bytes(members: int, dims: int) -> int:
    """About how large a publication grows: every member's plan (its ``dims`` float64) and its keys."""
    return members * (dims * 8 + 40) + 256


def check_fits(members: int, dims: int) -> None:
    """``ValueError`` if a round this large could not be carried (the envelope's cap)."""
    size = message_bytes(members, dims)
    if size > MAX_PAYLOAD:
        raise ValueError(
            f"COHDA over the mesh carries every agent's plan in each message: {members} agents x {dims} cells "
            f"is ~{size // 1024} kB, over the mesh's {MAX_PAYLOAD // 1024} kB per message"
        )


def publication_body(publication: Publication) -> dict:
    message = publication.message
    body: dict = {"latest": publication.latest, "message": None}
    if message is not None:
        best = message.best
        body["message"] = {
            "known": [
                [a, h.plan, h.counter, h.hover.astype(_F8, copy=False).tobytes(), h.energy] for a, h in message.known
            ],
            "best": {
                "selection": [list(pair) for pair in best.selection],
                "shortfall": best.objective[0],
                "energy": best.objective[1],
                "finder": best.finder,
            },
        }
    return body


def parse_publication(envelope: Envelope, dims: int) -> Publication:
    """A neighbour's publication, or ``CohdaWireError`` naming what is wrong with it."""
    body = validate(PublicationBody, _tuples(envelope.body), CohdaWireError, "invalid-body")
    if body.message is None:
        return Publication(envelope.iteration, envelope.sender, None, body.latest)
    known = []
    for agent, plan, counter, raw, energy in body.message.known:
        if len(raw) != dims * 8:
            raise CohdaWireError("invalid-body", f"agent {agent}'s plan has {len(raw)} bytes, expected {dims * 8}")
        hover = np.frombuffer(raw, dtype=_F8)
        if not (np.isfinite(hover).all() and math.isfinite(energy)) or min(agent, plan, counter) < 0:
            raise CohdaWireError("invalid-body", f"agent {agent}'s choice holds a negative or non-finite value")
        known.append((agent, Heard(plan, counter, hover, energy)))
    best = body.message.best
    if not (math.isfinite(best.shortfall) and math.isfinite(best.energy)):
        raise CohdaWireError("invalid-body", "the best selection's objective must be finite")
    found = Best(tuple(best.selection), (best.shortfall, best.energy), best.finder)
    return Publication(envelope.iteration, envelope.sender, Message(envelope.sender, tuple(known), found), body.latest)


def _tuples(body: dict) -> dict:
    """msgpack gives lists; the model's pairs and rows are tuples (strict mode takes no list for one)."""
    message = body.get("message")
    if not isinstance(message, dict):
        return body
    known, best = message.get("known"), message.get("best")
    fixed = dict(message)
    if isinstance(known, list):
        fixed["known"] = [tuple(row) if isinstance(row, list) else row for row in known]
    if isinstance(best, dict) and isinstance(best.get("selection"), list):
        fixed["best"] = {**best, "selection": [tuple(p) if isinstance(p, list) else p for p in best["selection"]]}
    return {**body, "message": fixed}
