"""The Zenoh bus: drives the same sans-IO ``EposAgent`` as the in-memory bus, over the mesh.

One process hosts one agent (a drone) or many (scale tests); they share one session. A round
(run number ``run``) goes through four phases, each bounded in time:

1. **declare**: subscribe to the children's ``up`` keys and the parents' ``down`` keys, watch
   the liveliness of members (``alive/*``) and of finished agents (``epos/<run>/done/*``), then
   declare the hosted agents' ``alive`` tokens (subscriptions first, so whoever sees a token
   can already reach its subscriptions);
2. **join**: wait until every expected member's token is seen and every ``up`` publisher has
   its subscriber (nothing is sent before its receiver is known to listen);
3. **iterate**: start the agents and dispatch messages until every hosted agent is done. A
   member whose token disappears and does not come back within ``membership.CONFIRM_S``, or a
   silence longer than ``step_timeout``, ends the round with ``RoundFailed``. A token that comes
   back belonged to a member that was only slow: its links closed and reopened, and whatever
   was sent meanwhile may be lost, so every hosted agent sends its last message once more
   (the receiver drops what it already has as a duplicate or an old iteration);
4. **finish**: declare ``done`` tokens and wait until every member is done, so no process
   closes its session before everything it sent has been consumed.

Every message is checked at the edge: undecodable, invalid, foreign (another mission), stale
(another run), spoofed (sender does not match its key) or unacceptable to the agent
(``ProtocolError``: unknown sender, duplicate, old iteration) is dropped and counted by reason.

The protocol's part (which keys a hosted agent listens to and publishes on, how it starts, when
it is done, how a checked envelope reaches it) is a handful of methods; ``agents.cohda_bus``
overrides them for COHDA's steps and keeps the rest of the round as it is.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh

from swarmsense.agents.agent import EposAgent, IterationRecord, Phase, ProtocolError
from swarmsense.agents.messages import Down, Send, Up
from swarmsense.agents.wire import WireError, down_body, parse_down, parse_up, up_body
from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.envelope import Envelope, EnvelopeError, decode, pack
from swarmsense.transport.keys import KeySpace, agent_of
from swarmsense.transport.membership import CONFIRM_S, Membership

IterationHook = Callable[[EposAgent, IterationRecord], None]

AUDIT_S = 1.0
"""Real seconds of silence mid-round after which the bus asks the mesh which members are alive
(and again after each as long): a departure whose liveliness event it never got is found so,
``CONFIRM_S`` after the first answer that lacks the member, well inside the step timeout."""


class RoundFailed(RuntimeError):
    """The round cannot complete (a member left, or the mesh went silent); ``str()`` says why."""


@dataclass(frozen=True)
class RoundConfig:
    """The run number and the time bounds of one round.

    ``run`` grows with every (re)planning round; traffic of any other run is dropped, so
    a later round can restart with the survivors while stragglers of the old one still
    publish. Timeouts are per phase, on the monotonic clock. ``step_timeout`` is the backstop
    behind liveliness: after a cut link, Zenoh (1.10.2, peer mode) was seen to keep one of the
    links, and the tokens behind it, open on the isolated side; silence still ends the round.
    """

    run: int = 1
    join_timeout: float = 60.0
    step_timeout: float = 5.0
    finish_timeout: float = 30.0


@dataclass
class BusReport:
    """What one process's bus did in a round (for the records and the benchmarks)."""

    run: int
    hosted: list[int]
    sent: int = 0
    sent_bytes: int = 0
    received: int = 0
    received_bytes: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    drop_examples: list[str] = field(default_factory=list)
    joined_s: float = 0.0
    """Monotonic time when membership was complete and every publisher matched."""
    finished_s: float = 0.0
    """Monotonic time when the last hosted agent finished its last iteration."""
    all_done_s: float = 0.0
    """Monotonic time when every member of the round was seen done."""
    busy_s: float = 0.0
    """Time spent handling messages (decode, EPOS, encode, publish) while iterating."""
    cpu_s: float = 0.0
    """CPU time of the whole process (every thread, Zenoh's included) from joined to finished."""
    returned: int = 0
    """Members whose token vanished and came back within the confirmation (not departures)."""
    away_s: float = 0.0
    """The longest such member stayed away (real s), to be read against ``CONFIRM_S``."""
    resent: int = 0
    """Messages sent once more after such a return (the receivers keep the first copy)."""
    unheard: int = 0
    """Members found gone by asking the mesh after a silence: their token's vanishing never came."""

    @property
    def epos_seconds(self) -> float:
        return self.finished_s - self.joined_s


@dataclass(frozen=True)
class BusHooks:
    """What the bus's host hears: each agent's iteration as it ends, and the moment every member joined."""

    on_iteration: IterationHook | None = None
    on_joined: Callable[[], None] | None = None


class MeshBus:
    """Hosts ``agents`` (all of one run) on ``mesh``; ``members`` are every agent of the round."""

    MAX_DROP_EXAMPLES = 20

    def __init__(
        self,
        mesh: Mesh,
        keys: KeySpace,
        agents: Sequence[EposAgent],
        members: Sequence[int],
        config: RoundConfig = RoundConfig(),
        hooks: BusHooks | None = None,
    ) -> None:
        self.mesh = mesh
        self.keys = keys
        self.agents = {a.agent: a for a in agents}
        self.members = sorted(members)
        missing = sorted(set(self.agents) - set(self.members))
        if missing:
            raise ValueError(f"hosted agents {missing} are not members of the round")
        self.config = config
        hooks = hooks or BusHooks()
        self.on_iteration = hooks.on_iteration
        self.on_joined = hooks.on_joined
        self.report = BusReport(config.run, sorted(self.agents))
        self.alive = Membership.of(self.members)
        self.done = Membership.of(self.members)
        self._dim = next(iter(self.agents.values())).plans.shape[1] if self.agents else 0
        self._up_route: dict[str, EposAgent] = {}
        self._down_route: dict[str, list[EposAgent]] = {}
        self._up_pub: dict[int, zenoh.Publisher] = {}
        self._down_pub: dict[int, zenoh.Publisher] = {}
        self._history_len = {a: 0 for a in self.agents}
        self._last_sent: dict[int, tuple[zenoh.Publisher, bytes]] = {}
        """Per hosted agent, its last message and the publisher it went on (sent again after a return)."""
        self._joining = True
        self._absent: dict[int, float] = {}
        """Members an audit found without a token: monotonic time of the first answer that lacked them."""
        self._alive_prefix = keys.alive_all[:-1]
        self._done_prefix = keys.done_all(config.run)[:-1]

    # ------------------------------------------------------------------ public
    async def run(self) -> BusReport:
        """Run the round to completion on every member, or raise ``RoundFailed``."""
        inbox = self._declare()
        pending = await self._join(inbox)
        self.report.joined_s = time.monotonic()
        cpu_started = time.process_time()
        if self.on_joined is not None:
            self.on_joined()
        self._start()
        for item in pending:
            self._handle(*item)
        await self._iterate(inbox)
        self.report.finished_s = time.monotonic()
        self.report.cpu_s = time.process_time() - cpu_started
        for agent_id in self.agents:
            self.mesh.declare_token(self.keys.done(self.config.run, agent_id))
        await self._finish(inbox)
        self.report.all_done_s = time.monotonic()
        return self.report

    # ------------------------------------------------------------------ phases
    def _declare(self) -> Inbox:
        run = self.config.run
        inbox = self.mesh.inbox()
        self._declare_routes(inbox)
        self.mesh.watch_liveliness(self.keys.alive_all, inbox)
        self.mesh.watch_liveliness(self.keys.done_all(run), inbox)
        for agent_id in self.agents:
            self.mesh.declare_token(self.keys.alive(agent_id))
        return inbox

    # ------------------------------------------------------------------ the protocol's part (EPOS here)
    def _declare_routes(self, inbox: Inbox) -> None:
        """Subscribe to what the hosted agents receive and make the publishers of what they send."""
        run = self.config.run
        for agent in self.agents.values():
            node = agent.node
            for child in node.children:
                key = self.keys.up(run, child)
                self._up_route[key] = agent
                self.mesh.subscribe(key, inbox)
            if node.parent is not None:
                key = self.keys.down(run, node.parent)
                if key not in self._down_route:
                    self._down_route[key] = []
                    self.mesh.subscribe(key, inbox)
                self._down_route[key].append(agent)
                self._up_pub[agent.agent] = self.mesh.publisher(self.keys.up(run, agent.agent))
            if node.children:
                self._down_pub[agent.agent] = self.mesh.publisher(self.keys.down(run, agent.agent))

    def _publishers(self) -> list[zenoh.Publisher]:
        """Every publisher that needs its subscriber before the round begins."""
        return [*self._up_pub.values(), *self._down_pub.values()]

    def _start(self) -> None:
        for agent in self.agents.values():
            self._dispatch(agent.agent, agent.start())
            self._after_receive(agent)

    def _finished(self) -> bool:
        return all(a.done for a in self.agents.values())

    def _unready(self) -> list[int]:
        """Members whose subscriptions this round cannot yet count on (EPOS: none; its sends follow receipts)."""
        return []

    def _token(self, key: str, present: bool) -> bool:
        """Whether a liveliness change is the protocol's own (and taken)."""
        return False

    def _route(self, key: str, envelope: Envelope) -> None:
        """Deliver a checked envelope to the hosted agents it is for."""
        try:
            agent = self._up_route.get(key)
            if agent is not None:
                self._deliver(agent, parse_up(envelope, self._dim))
                return
            receivers = self._down_route.get(key)
            if receivers is None:
                self._drop("unrouted", key, "no hosted agent listens here")
                return
            down, approvals = parse_down(envelope, self._dim)
            for receiver in receivers:
                approved = approvals.get(receiver.agent)
                if approved is None:
                    self._drop("invalid-body", key, f"no approval for child {receiver.agent}")
                    continue
                self._deliver(receiver, down._replace(approved=approved))
        except WireError as exc:
            self._drop(exc.reason, key, str(exc))

    async def _wait_until(
        self, inbox: Inbox, reached: Callable[[], bool], timeout: float, on_item: Callable[[str, object], None]
    ) -> bool:
        """Feed ``on_item`` until ``reached()``; False if ``timeout`` seconds passed first."""
        deadline = time.monotonic() + timeout
        while not reached():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            item = await self._next(inbox, remaining)
            if item is not None:
                on_item(*item)
        return True

    async def _next(self, inbox: Inbox, timeout: float) -> tuple[str, object] | None:
        """The next inbox item within ``timeout`` seconds (None if none came), ending the round
        if a vanished member's confirmation runs out first.

        What already waits in the inbox is read before any confirmation: a starved process
        must not count a member gone whose token's return it simply has not read yet.
        """
        item = inbox.get_nowait()
        if item is not None:
            return item
        self._confirm()
        due = self.alive.next_due()
        wait = timeout if due is None else max(0.0, min(timeout, due - time.monotonic()))
        try:
            return await inbox.get(wait)
        except TimeoutError:
            self._confirm()
            return None

    def _confirm(self) -> None:
        """Raise ``RoundFailed`` for a member whose token stayed away for ``CONFIRM_S``."""
        for agent in self.alive.due():
            if agent in self.done.seen:
                self.alive.suspects.pop(agent, None)  # it finished the round: everything it sent is out
                continue
            if self._joining:
                raise RoundFailed(f"run {self.config.run}: member {agent} left the mesh before the round started")
            raise RoundFailed(
                f"run {self.config.run}: member {agent} left the mesh mid-round (process killed, hung or cut off)"
            )

    async def _join(self, inbox: Inbox) -> list[tuple[str, object]]:
        """Wait for every member and for every publisher's subscriber; buffer early messages."""
        deadline = time.monotonic() + self.config.join_timeout
        pending: list[tuple[str, object]] = []

        def on_item(key: str, value: object) -> None:
            if isinstance(value, bool):
                self._liveliness(key, value)
            else:
                pending.append((key, value))

        def joined() -> bool:
            return self.alive.complete and not self._unready()

        if not await self._wait_until(inbox, joined, self.config.join_timeout, on_item):
            who = _ids(self.alive.missing) if not self.alive.complete else _ids(self._unready())
            within = f"{self.config.join_timeout:g} s"
            raise RoundFailed(f"run {self.config.run}: members {who} did not join within {within}")
        unmatched = await self.mesh.wait_matching(self._publishers(), max(0.5, deadline - time.monotonic()))
        if unmatched:
            raise RoundFailed(f"run {self.config.run}: nobody subscribed to {', '.join(unmatched[:5])}")
        self._joining = False
        while (item := inbox.get_nowait()) is not None:
            if isinstance(item[1], bool):
                self._liveliness(*item)
            else:
                pending.append(item)
        return pending

    async def _iterate(self, inbox: Inbox) -> None:
        timeout = self.config.step_timeout
        clock = time.perf_counter
        report = self.report
        last = audited = time.monotonic()
        while not self._finished():
            item = await self._next(inbox, min(last + timeout, audited + AUDIT_S) - time.monotonic())
            if item is None:
                now = time.monotonic()
                if now - last >= timeout:
                    raise RoundFailed(f"run {self.config.run}: no message for {timeout:g} s; {self._waiting_for()}")
                if now - audited >= AUDIT_S:
                    audited = now
                    await self._audit()
                continue  # (or woke up for a suspect's confirmation, which it passed)
            last = audited = time.monotonic()
            started = clock()
            self._handle(*item)
            report.busy_s += clock() - started

    async def _finish(self, inbox: Inbox) -> None:
        if not await self._wait_until(inbox, lambda: self.done.all_seen, self.config.finish_timeout, self._handle):
            raise RoundFailed(
                f"run {self.config.run}: members {_ids(self.done.never_seen)} did not finish within "
                f"{self.config.finish_timeout:g} s after this process did"
            )

    # ------------------------------------------------------------------ messages
    def _handle(self, key: str, value: object) -> None:
        if isinstance(value, bool):
            self._liveliness(key, value)
            return
        assert isinstance(value, bytes)
        report = self.report
        report.received += 1
        report.received_bytes += len(value)
        try:
            envelope = decode(value)
        except EnvelopeError as exc:
            self._drop(exc.reason, key, str(exc))
            return
        if envelope.mission != self.keys.mission:
            self._drop("foreign-mission", key, f"mission {envelope.mission!r}")
            return
        if envelope.run != self.config.run:
            self._drop("other-run", key, f"run {envelope.run}")
            return
        if envelope.sender != agent_of(key):
            self._drop("sender-mismatch", key, f"sender {envelope.sender}")
            return
        self._route(key, envelope)

    def _deliver(self, agent: EposAgent, message: Up | Down) -> None:
        try:
            sends = agent.receive(message)
        except ProtocolError as exc:
            self._drop("protocol", "", str(exc))
            return
        self._dispatch(agent.agent, sends)
        self._after_receive(agent)

    def _after_receive(self, agent: EposAgent) -> None:
        if self.on_iteration is None:
            return
        seen = self._history_len[agent.agent]
        history = agent.history
        for record in history[seen:]:
            self.on_iteration(agent, record)
        self._history_len[agent.agent] = len(history)

    def _dispatch(self, sender: int, sends: list[Send]) -> None:
        """Publish an agent's sends: each UP as is, its DOWNs of one iteration as one message."""
        downs: list[tuple[int, Down]] = []
        mission, run = self.keys.mission, self.config.run
        for send in sends:
            message = send.message
            if isinstance(message, Up):
                if downs:
                    self._publish_downs(sender, downs)
                    downs = []
                payload = pack(mission, run, message.iteration, sender, up_body(message))
                self._up_pub[sender].put(payload)
                self._last_sent[sender] = (self._up_pub[sender], payload)
                self._count_sent(payload)
            else:
                if downs and downs[0][1].iteration != message.iteration:
                    self._publish_downs(sender, downs)
                    downs = []
                downs.append((send.to, message))
        if downs:
            self._publish_downs(sender, downs)

    def _publish_downs(self, sender: int, downs: list[tuple[int, Down]]) -> None:
        payload = pack(self.keys.mission, self.config.run, downs[0][1].iteration, sender, down_body(downs))
        self._down_pub[sender].put(payload)
        self._last_sent[sender] = (self._down_pub[sender], payload)
        self._count_sent(payload)

    def _count_sent(self, payload: bytes) -> None:
        self.report.sent += 1
        self.report.sent_bytes += len(payload)

    def _drop(self, reason: str, key: str, detail: str) -> None:
        self.report.dropped[reason] += 1
        if len(self.report.drop_examples) < self.MAX_DROP_EXAMPLES:
            self.report.drop_examples.append(f"{reason} {key}: {detail}".strip())

    # ------------------------------------------------------------------ membership
    def _liveliness(self, key: str, present: bool) -> None:
        if self._token(key, present):
            return
        if key.startswith(self._done_prefix):
            self.done.update(key, present)
            return
        if not key.startswith(self._alive_prefix):
            return
        returned = self.alive.returned
        change = self.alive.update(key, present)
        if change is None or self.alive.returned == returned:
            return  # a join, or a vanish (a suspect until ``_confirm`` decides)
        # It was only slow: its links closed and reopened, and a message may have been lost with them.
        self.report.returned += 1
        self.report.away_s = max(self.report.away_s, self.alive.away_s)
        for publisher, payload in self._last_sent.values():
            publisher.put(payload)
            self.report.resent += 1
            self._count_sent(payload)

    async def _audit(self) -> None:
        """After a silence, compare the members this bus counts present with the mesh's answer.

        A liveliness event can be missed: in a CI run, nine agents of a re-planning round
        confirmed a member's exit, and the tenth went on counting it present and stalled until the
        step timeout, too late for the survivors' next round (how its event was lost is not
        known). A member absent from two answers ``CONFIRM_S`` apart is taken to have vanished at
        the first (``_confirm`` then ends the round naming it); one answer alone could miss a token
        whose links are reopening.
        """
        tokens = await self.mesh.live_tokens(self.keys.alive_all, AUDIT_S / 2)
        if tokens is None:
            return
        live = {agent_of(key) for key in tokens}
        now = time.monotonic()
        for agent in sorted(self.alive.present - set(self.agents)):
            if agent in live or agent in self.done.seen:
                self._absent.pop(agent, None)
                continue
            first = self._absent.setdefault(agent, now)
            if now - first >= CONFIRM_S:
                self.alive.update(self.keys.alive(agent), False)
                self.alive.suspects[agent] = first
                self.report.unheard += 1

    def _waiting_for(self) -> str:
        parts = []
        for agent in self.agents.values():
            awaited = agent.waiting_for()
            if agent.phase is Phase.WAIT_CHILDREN:
                parts.append(f"agent {agent.agent} waits for children {_ids(awaited)} in iteration {agent.iteration}")
            elif agent.phase is Phase.WAIT_PARENT:
                parts.append(f"agent {agent.agent} waits for parent {awaited[0]} in iteration {agent.iteration}")
            if len(parts) >= 3:
                break
        return "; ".join(parts) or "every hosted agent is done"


def _ids(ids: Sequence[int]) -> str:
    shown = ", ".join(str(i) for i in ids[:10])
    return shown + (f" (+{len(ids) - 10} more)" if len(ids) > 10 else "")
