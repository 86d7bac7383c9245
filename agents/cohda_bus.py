"""COHDA over the Zenoh mesh: the round shell of ``MeshBus`` (declare, join, iterate, finish; the
membership, the silence bound, the drops) with COHDA's step publications in place of EPOS's tree.

Each hosted agent publishes on its own key (``epos/<run>/cohda/<agent>``) and subscribes to its
neighbours' keys of the seeded small-world graph every process builds alike
(``agents.cohda.cohda_steppers``). A publication is delivered to each hosted neighbour of its sender
(in a process that hosts many agents, neighbours may share a session: Zenoh delivers locally).
What cannot be taken (not a neighbour, a step already had, a stale one) is dropped and counted
under ``protocol``; an undecodable body under its reason, like every EPOS message.

Unlike EPOS, whose every send answers a message received (so its receiver surely listens), an
agent publishes its step 0 unasked: in a re-planning round its neighbours' processes may not have
subscribed yet (their ``alive`` tokens are the last round's). So each hosted agent declares a
liveliness token on its own key once its subscriptions are declared, and the round starts only
when every neighbour's token is seen: what Zenoh delivers in order tells that its subscriptions
are known.
"""

from __future__ import annotations

from collections.abc import Sequence

import zenoh

from swarmsense.agents.cohda import CohdaStepper, Publication, StepError
from swarmsense.agents.cohda_wire import CohdaWireError, check_fits, parse_publication, publication_body
from swarmsense.agents.mesh_bus import BusHooks, MeshBus, RoundConfig
from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.envelope import Envelope, pack
from swarmsense.transport.keys import KeySpace
from swarmsense.transport.membership import Membership


class CohdaBus(MeshBus):
    """Hosts COHDA ``steppers`` (all of one run) on ``mesh``; ``members`` are every agent of the round."""

    def __init__(
        self,
        mesh: Mesh,
        keys: KeySpace,
        steppers: Sequence[CohdaStepper],
        members: Sequence[int],
        config: RoundConfig | None = None,
        hooks: BusHooks | None = None,
    ) -> None:
        super().__init__(mesh, keys, steppers, members, config or RoundConfig(), hooks)  # type: ignore[arg-type]
        self.steppers = {s.agent: s for s in steppers}
        check_fits(len(self.members), self._dim)
        self._routes: dict[str, list[CohdaStepper]] = {}
        self._pub: dict[int, zenoh.Publisher] = {}
        wanted = {n for s in steppers for n in s.cohda.neighbours}
        self._ready = Membership.of(sorted(wanted))
        """The hosted agents' neighbours whose round token (and so their subscriptions) is seen."""
        self._ready_prefix = keys.cohda(self.config.run, 0)[:-1]

    def _declare_routes(self, inbox: Inbox) -> None:
        run = self.config.run
        for stepper in self.steppers.values():
            for neighbour in stepper.cohda.neighbours:
                key = self.keys.cohda(run, neighbour)
                if key not in self._routes:
                    self._routes[key] = []
                    self.mesh.subscribe(key, inbox)
                self._routes[key].append(stepper)
            if stepper.cohda.neighbours:
                self._pub[stepper.agent] = self.mesh.publisher(self.keys.cohda(run, stepper.agent))
        self.mesh.watch_liveliness(self._ready_prefix + "*", inbox)
        for stepper in self.steppers.values():  # (after the subscriptions: seen, they are known)
            self.mesh.declare_token(self.keys.cohda(run, stepper.agent))

    def _unready(self) -> list[int]:
        return self._ready.never_seen  # (a token that vanishes later belongs to an agent done with the round)

    def _token(self, key: str, present: bool) -> bool:
        if not key.startswith(self._ready_prefix):
            return False
        self._ready.update(key, present)
        return True

    def _publishers(self) -> list[zenoh.Publisher]:
        return list(self._pub.values())

    def _start(self) -> None:
        for stepper in self.steppers.values():
            self._send(stepper.start())

    def _finished(self) -> bool:
        return all(s.done for s in self.steppers.values())

    def _route(self, key: str, envelope: Envelope) -> None:
        receivers = self._routes.get(key)
        if receivers is None:
            self._drop("unrouted", key, "no hosted agent listens here")
            return
        try:
            publication = parse_publication(envelope, self._dim)
        except CohdaWireError as exc:
            self._drop(exc.reason, key, str(exc))
            return
        for receiver in receivers:
            try:
                self._send(receiver.receive(publication))
            except StepError as exc:
                self._drop("protocol", key, str(exc))

    def _send(self, publications: list[Publication]) -> None:
        mission, run = self.keys.mission, self.config.run
        for publication in publications:
            publisher = self._pub.get(publication.sender)
            if publisher is None:
                continue  # an agent without neighbours (a round of one, after a re-plan): nobody to tell
            payload = pack(mission, run, publication.step, publication.sender, publication_body(publication))
            publisher.put(payload)
            self._last_sent[publication.sender] = (publisher, payload)
            self._count_sent(payload)

    def _waiting_for(self) -> str:
        parts = [
            f"agent {s.agent} waits for neighbours {', '.join(map(str, s.waiting_for()))} at step {s.step}"
            for s in self.steppers.values()
            if not s.done
        ]
        return "; ".join(parts[:3]) or "every hosted agent is done"
