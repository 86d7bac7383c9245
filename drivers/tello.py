"""The Tello driver: djitellopy 2.5.0 over UDP, made safe for several agents on one laptop.

djitellopy binds 0.0.0.0:8889 and 0.0.0.0:8890 once per process, which breaks a second agent
process on the same host (and an emulator on 127.0.0.x:8889). So, before the first ``Tello``,
``TelloLink`` binds a fixed per-process command port and a state port itself, hands the
command socket to djitellopy (``client_socket``), marks its threads as started, and runs its
own receivers (a malformed datagram is skipped, never fatal). Each drone is then told
``port <state> <video>`` (SDK 3.0) so its state comes to this process's port.

Rules from ``docs/platform-notes.md``: every command goes through one single-worker executor
per drone (djitellopy's reply list is unlocked); motions are sent **once** with a timeout of
distance/speed x 1.5 + a margin, and stale replies are drained before each command; a lost
``ok`` is never answered by resending the move; state is stamped on arrival and its age
checked; ``emergency`` bypasses the queue; arguments are cast to ``int`` and range-checked
before anything is sent.

Keeping the drone alive: from takeoff until it is told to land, a keeper thread sends
``keepalive`` whenever ``keepalive_s`` of *drone* time (real seconds x the time factor) have
passed since the last command was sent, whatever the flight is doing meanwhile (hovering at a
cell, holding while the swarm re-plans, waiting for its turn or for a reply, flying home). Its
wake-up is scheduled for that moment; a keepalive that falls due during a motion goes out right
after the motion's reply (one worker: never during a motion), unless the flight's next command
does. The keeper is a thread, so that a busy event loop cannot silence the drone. No motion may last longer than
``LONGEST_SILENCE_S``, so the drone hears a command at least every ~10 s under either reading of
the Tello's 15 s auto-land rule.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import socket
import threading
import time
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import djitellopy
import djitellopy.tello as tello_module

from swarmsense.drivers.base import AUTOLAND_S, LONGEST_SILENCE_S, SDK_PORT, DroneError, DroneUnresponsive
from swarmsense.drivers.clock import Clock, FixedClock
from swarmsense.drivers.frame import Frame
from swarmsense.drivers.frames import FrameGrabber
from swarmsense.drivers.mission_pads import PAD_REACH_CM
from swarmsense.drivers.state import DroneState, StateError, parse_state

log = logging.getLogger(__name__)
djitellopy.Tello.LOGGER.setLevel(logging.WARNING)

ABORTED = "Aborting command"
"""Prefix of a reply that never came (the wording djitellopy uses for the same case)."""

REPLY_BUDGET_S = AUTOLAND_S - 1.5
"""Drone seconds from sending a command to giving up on its reply, at most, while airborne: no
command can go out during the wait (one worker), so the wait itself must end early enough for
the next one (the ``battery?`` that checks a lost reply, a keepalive) to arrive within 15 s.
A query's or setting's reply on the ground has the same budget (``_reply_timeout``)."""
GROUND_REPLY_FLOOR_S = 0.25
"""Real seconds a reply on the ground is waited for at least, however fast the drone's clock: a
busy host's loopback answers in tens of ms; the wait on a lost one is bounded by the budget."""


class _SdkTello(djitellopy.Tello):
    """djitellopy's ``Tello`` without its destructor.

    ``Tello.__del__`` deletes the host's entry in djitellopy's module-wide ``drones`` table
    (and sends ``land`` if djitellopy thinks it flies) whenever the garbage collector gets to
    it: after a later ``TelloDrone`` for the same host (the next round's) registered its own
    entry, which then vanished mid-flight (seen in tests as a ``KeyError`` in a query).
    ``TelloDrone.close`` does the clean-up instead, once, at the right time.
    """

    def __del__(self) -> None:
        pass


Address = tuple[str, int]
"""A drone's (host, SDK port)."""


@dataclass
class Mailbox:
    """One drone's replies as the link receives them, and the event a waiting command wakes on."""

    responses: list[bytes] = field(default_factory=list)
    arrived: threading.Event = field(default_factory=threading.Event)
    on_state: Callable[[DroneState], None] = lambda state: None


class TelloLink:
    """This process's UDP sockets for every Tello it drives; replies and state routed by the drone's
    address *and* port (two drones may share a host: emulated ones on ports of their own)."""

    _current: TelloLink | None = None

    def __init__(self, command_port: int, state_port: int, bind_host: str = "") -> None:
        if tello_module.threads_initialized and TelloLink._current is None:
            raise DroneError("djitellopy already bound its own sockets in this process")
        self.command_socket = _bind(bind_host, command_port, "command")
        self.state_socket = _bind(bind_host, state_port, "state")
        # The ports really bound (0 = any free port).
        self.command_port = self.command_socket.getsockname()[1]
        self.state_port = self.state_socket.getsockname()[1]
        self._mailboxes: dict[Address, Mailbox] = {}
        self.bad_datagrams = 0
        self.strangers = 0
        """Datagrams from an address no drone of this link has (dropped)."""
        self._closed = False
        tello_module.client_socket = self.command_socket
        tello_module.threads_initialized = True
        for target, name in ((self._receive_replies, "tello-replies"), (self._receive_state, "tello-state")):
            threading.Thread(target=target, name=name, daemon=True).start()
        TelloLink._current = self

    @classmethod
    def shared(cls, command_port: int, state_port: int) -> TelloLink:
        """The process's link, created on first use (djitellopy has one command socket per process)."""
        if cls._current is None or cls._current._closed:
            cls._current = None
            return cls(command_port, state_port)
        return cls._current

    def register(self, address: Address, on_state: Callable[[DroneState], None]) -> Mailbox:
        """A new mailbox for the drone at ``address``: its replies and state from now on (an earlier
        driver of the same drone, a round before, gets nothing more)."""
        box = self._mailboxes[address] = Mailbox(on_state=on_state)
        return box

    def forget(self, address: Address, box: Mailbox) -> None:
        """Route nothing more to ``box`` (if it is still ``address``'s: a later driver's stays)."""
        if self._mailboxes.get(address) is box:
            del self._mailboxes[address]

    def _route(self, address: Address) -> Mailbox | None:
        """The mailbox a datagram from ``address`` belongs to: its drone's by host and port, or, for a
        drone whose datagrams come from another port of its host (a real Tello's state may), the one
        drone of this link at that host. None: nobody's."""
        box = self._mailboxes.get(address)
        if box is not None:
            return box
        same_host = [b for (host, _), b in list(self._mailboxes.items()) if host == address[0]]
        return same_host[0] if len(same_host) == 1 else None

    def _datagrams(self, sock: socket.socket):
        """(address, bytes) of every datagram until the socket is closed."""
        while not self._closed:
            try:
                data, address = sock.recvfrom(2048)
            except OSError:
                return
            if address is None:  # the socket was shut down
                return
            yield (address[0], address[1]), data

    def _receive_replies(self) -> None:
        for address, data in self._datagrams(self.command_socket):
            box = self._route(address)
            if box is None:
                self.strangers += 1
                continue
            box.responses.append(data)
            box.arrived.set()

    def _receive_state(self) -> None:
        for address, data in self._datagrams(self.state_socket):
            try:
                state = parse_state(data)
            except StateError:
                self.bad_datagrams += 1  # one bad packet must not end the stream (djitellopy's would)
                continue
            box = self._route(address)
            if box is None:
                self.strangers += 1
                continue
            box.on_state(state)

    def close(self) -> None:
        self._closed = True
        for sock in (self.command_socket, self.state_socket):
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        tello_module.threads_initialized = False
        if TelloLink._current is self:
            TelloLink._current = None


def _bind(host: str, port: int, what: str) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise DroneError(f"cannot bind the Tello {what} port {port}: {exc}") from None
    return sock


@dataclass(frozen=True)
class TelloTiming:
    """A driver's clocks: the time factor of an emulated drone, how long a reply is waited for (real
    s), how old a state packet may be before the drone counts as silent (real s), the drone
    seconds without a command before a ``keepalive`` (None: no keeper), and the drone clock
    (``drivers.clock``: an emulated fleet's shared one; None: real time x ``time_factor``)."""

    time_factor: float = 1.0
    response_timeout: float = 3.0
    stale_after_s: float = 1.5
    keepalive_s: float | None = 5.0
    clock: Clock | None = None


@dataclass(frozen=True)
class ReplyWait:
    """How long a reply is waited for: ``drone_s`` of drone time, but no less than ``real_min_s``
    and no more than ``real_max_s`` of real time. On drone time so that a host that stalls (which
    holds an emulated fleet's clock) does not turn a late reply into a silent drone."""

    drone_s: float = math.inf
    real_min_s: float = 0.0
    real_max_s: float = math.inf

    def expired(self, real_elapsed: float, drone_elapsed: float) -> bool:
        """``real_elapsed``: the link's seconds (real time less what a fleet clock stood still)."""
        return real_elapsed > self.real_max_s or (drone_elapsed > self.drone_s and real_elapsed > self.real_min_s)

    def later(self, real_s: float) -> ReplyWait:
        """The same wait, ``real_s`` longer on both clocks (the loop's bound around the worker's)."""
        return ReplyWait(self.drone_s + real_s, self.real_min_s + real_s, self.real_max_s + real_s)

    def __str__(self) -> str:
        if math.isinf(self.drone_s):
            return f"{self.real_max_s:g} s"
        return f"{self.drone_s:.1f} drone s"


class TelloDrone:
    """One Tello (or emulated Tello) at ``host``:``port``, driven through djitellopy."""

    def __init__(
        self,
        name: str,
        address: str | Address,
        link: TelloLink,
        video_port: int = 0,
        timing: TelloTiming | None = None,
    ) -> None:
        timing = timing or TelloTiming()
        self.name = name
        self.address: Address = (address, SDK_PORT) if isinstance(address, str) else address
        self.host = self.address[0]
        self.link = link
        self.video_port = video_port
        """This end's video port (0: any free one, bound at ``connect`` and then told the drone)."""
        self._reserved_video: FrameGrabber | None = None
        """The video port's grabber, bound at ``connect`` (before ``port`` names it), started by ``start_video``."""
        self.time_factor = timing.time_factor
        self.clock: Clock = timing.clock if timing.clock is not None else FixedClock(timing.time_factor)
        self.response_timeout = timing.response_timeout
        self.stale_after_s = timing.stale_after_s
        self.keepalive_s = timing.keepalive_s
        self.tello = _SdkTello(self.host, retry_count=1)
        self.tello.address = self.address  # (djitellopy sends to its class's port otherwise: 8889)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"tello-{name}")
        self._latest: DroneState | None = None
        self._subscribers: list[asyncio.Queue[DroneState]] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self.lost_replies: list[str] = []
        self._grabber: FrameGrabber | None = None
        self._last_reply_at = -math.inf
        """Drone time of the last reply (the Tello needs a pause before the next command)."""
        self._unsure = False
        """A reply wait expired: a late reply may still come, and be taken for the next one's."""
        self._abandon = threading.Event()
        """Set by ``emergency`` and ``close``: a command still waiting for its reply gives up."""
        self._sent_at: float | None = None
        """Drone time the last command went out."""
        self._keeper: tuple[threading.Thread, threading.Event] | None = None
        """The keeper thread and the event that ends it, from takeoff until the drone is told to land."""
        self._queued = 0
        """Items handed to the worker and not yet done (counted in the threads, under ``_work``)."""
        self._work = threading.Condition()
        self.keepalives = 0
        """``keepalive``s sent (by the keeper, while airborne)."""
        self.resyncs = 0
        """Times a reply wait expired and the driver made sure of the drone before sending again."""
        self.late_replies: list[str] = []
        """Replies that came after their wait expired (skipped by ``_resync``, never taken as another's)."""
        self.reply_lost_s = 0.0
        """Drone seconds lost replies kept the flight waiting: a motion's wait past the motion, and the
        time a command waited behind a lost reply (a keepalive's, most often) and its resync."""
        self._lost_since: float | None = None
        """Drone time at which the last lost reply's wait began (None: the next command is not behind one)."""
        self.longest_silence_s = 0.0
        """The longest gap, in drone seconds, between two commands sent while the keeper ran."""
        self._mailbox = link.register(self.address, self._on_state)

    # ------------------------------------------------------------------ state
    def _on_state(self, state: DroneState) -> None:
        self._latest = state
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._fan_out, state)

    def _fan_out(self, state: DroneState) -> None:
        for queue in self._subscribers:
            if queue.qsize() < 100:
                queue.put_nowait(state)

    async def next_state(self, timeout: float = 1.5) -> DroneState:
        """The first state packet that arrives from now on (a reply can precede the state it implies)."""
        since = time.monotonic()
        deadline = since + timeout
        while (state := self._latest) is None or state.received <= since:
            if time.monotonic() > deadline:
                raise DroneUnresponsive(f"{self.name}: no state packet for {timeout:g} s")
            await asyncio.sleep(0.02)
        return state

    def _until_stale(self, longest: float = 0.25) -> float:
        """How long to wait before looking at the state again: until it would go stale, at most ``longest``.

        Polling at a fixed period would notice a silent drone up to a period late; waking when
        the last packet turns stale notices it at once.
        """
        state = self._latest
        if state is None:
            return longest
        return max(0.005, min(longest, self.stale_after_s - self._age(state) + 0.005))

    def _age(self, state: DroneState) -> float:
        """A packet's age in the link's seconds: real time, less any time the fleet's clock stood
        still (a stalled emulator sends no state, and is not a silent drone for it)."""
        clock = self.clock
        return (clock.now() - clock.at(state.received)) / clock.factor

    def latest(self) -> DroneState | None:
        """The last state packet if it is fresh (younger than ``stale_after_s``), else None."""
        state = self._latest
        if state is None or self._age(state) > self.stale_after_s:
            return None
        return state

    async def states(self) -> AsyncIterator[DroneState]:
        queue: asyncio.Queue[DroneState] = asyncio.Queue()
        self._subscribers.append(queue)
        try:
            while True:
                yield await queue.get()
        finally:
            self._subscribers.remove(queue)

    # ------------------------------------------------------------------ plumbing
    def _send(self, command: str, wait: ReplyWait, asked_at: float | None = None) -> str:
        """In the drone's worker thread: drain stale replies, send once, wait for one reply.

        Sent with djitellopy's ``send_command_without_return``; the reply is awaited here
        rather than in ``send_command_with_return``, which polls every 100 ms. At a time
        factor of 50 those 100 ms are 5 virtual seconds of hovering per command, which made
        emulated trips 30 % longer (and costlier) than the plan said. The wait wakes when the
        link's receiver signals a reply (a 2 ms poll was still 0.1 s of drone time per command
        at x50). The pause between commands the Tello needs (djitellopy's 0.1 s) is kept, on
        drone time like every other time. After a wait that expired, ``_resync`` first.
        """
        self.clock.wait_until(self._last_reply_at + self.tello.TIME_BTW_COMMANDS)
        try:
            return self._send_once(command, wait, asked_at)
        except KeyError:  # (``close`` took the drone out of djitellopy's registry while this ran)
            return f"{ABORTED} {command!r}: the drone was closed"

    def _send_once(self, command: str, wait: ReplyWait, asked_at: float | None) -> str:
        if self._unsure:
            battery = self._resync(wait)
            if battery is None:
                return f"{ABORTED} {command!r}: not sent: the drone did not answer 'battery?' after a lost reply"
            if command == "battery?":
                self._behind_lost(asked_at)
                return battery  # (just asked: the question a lost motion reply asks next)
        self._behind_lost(asked_at)
        reply = self._exchange(command, wait)
        if reply is None:
            self._unsure = not self._abandon.is_set()
            if self._abandon.is_set():
                return f"{ABORTED} {command!r}: abandoned (emergency or close)"
            return f"{ABORTED} {command!r}: no reply within {wait}"
        return reply

    def _behind_lost(self, asked_at: float | None) -> None:
        """In the worker, as a command the flight asked for at ``asked_at`` goes out: the drone seconds
        it waited behind a lost reply's wait and resync go into ``reply_lost_s`` (the drone hovered
        them, in no plan: one lost keepalive reply held a demo drone's way home 13.7 s)."""
        if asked_at is not None and self._lost_since is not None:
            if self._keeper is not None:
                self.reply_lost_s += max(0.0, self.clock.now() - max(asked_at, self._lost_since))
            self._lost_since = None

    def _exchange(self, command: str, wait: ReplyWait) -> str | None:
        """Drain, send once, and the first reply within ``wait`` (None: none, or abandoned)."""
        responses = self._mailbox.responses
        arrived = self._mailbox.arrived
        arrived.clear()
        responses.clear()
        self._sent(command)
        began = self.clock.now()
        while not responses:
            if self._expired(wait, began) or self._abandon.is_set():
                if not self._abandon.is_set():
                    self._lost_since = began
                return None
            arrived.wait(self._poll_s())  # wakes on a reply; looks at the abandon flag and the clocks
            arrived.clear()
        self._last_reply_at = self.clock.now()
        return responses.pop(0).decode("utf-8", errors="replace").strip()

    def _resync(self, wait: ReplyWait) -> str | None:
        """After a reply wait expired, before anything else is sent: a late reply may still come.

        A Tello's replies carry no sequence number, so a late ``ok`` would be taken for the next
        command's. First no motion may still be running (the state shows the drone at rest: a new
        motion to a Tello in motion answers ``error busy``), then ``battery?`` until its answer, a
        number that no other reply can be mistaken for, comes; whatever came before it is the lost
        one's. Bounded by ``wait`` per step. The battery's answer, or None: the drone did not answer.
        """
        began = self.clock.now()
        while not self._expired(wait, began) and not self._at_rest():
            if (self._latest is not None and self.latest() is None) or self._abandon.wait(self._poll_s()):
                return None  # a drone whose state went stale is silent: nothing to make sure of
        self.resyncs += 1
        reply = self._exchange("battery?", wait)
        responses = self._mailbox.responses
        began = self.clock.now()
        while reply is not None and not reply.strip().isdigit():
            self.late_replies.append(reply)
            while not responses:
                if self._expired(wait, began) or self._abandon.is_set():
                    return None
                self._mailbox.arrived.wait(self._poll_s())
            reply = responses.pop(0).decode("utf-8", errors="replace").strip()
        self._unsure = reply is None
        return reply

    def _expired(self, wait: ReplyWait, began: float) -> bool:
        """Whether ``wait``, begun at drone time ``began``, is over. Its real seconds are the link's:
        real time less any time the fleet's clock stood still (with no fleet clock: real time)."""
        drone_s = self.clock.now() - began
        return wait.expired(drone_s / self.clock.factor, drone_s)

    def _poll_s(self) -> float:
        """Real seconds between two looks at a wait's clocks: 50 ms, or a quarter drone second when
        accelerated (at x200 50 ms are 10 drone s: a wait expired that late leaves the drone silent)."""
        return min(0.05, max(0.001, self.clock.real_s(0.25)))

    def _at_rest(self) -> bool:
        """Whether the last fresh state shows no speed on any axis (a Tello reports dm/s)."""
        state = self.latest()
        if state is None:
            return False
        return all(abs(state.values.get(axis, 0.0)) < 1 for axis in ("vgx", "vgy", "vgz"))

    def _sent(self, command: str) -> None:
        """Send without waiting (any thread), and note when: the keeper counts from here."""
        now = self.clock.now()
        if self._keeper is not None and self._sent_at is not None:
            self.longest_silence_s = max(self.longest_silence_s, now - self._sent_at)
        self._sent_at = now
        self.tello.send_command_without_return(command)

    # ------------------------------------------------------------------ keeping it alive
    def _start_keeper(self) -> None:
        if self.keepalive_s is not None and self._keeper is None:
            stop = threading.Event()
            interval = self.keepalive_s
            thread = threading.Thread(
                target=self._keep_alive, args=(interval, stop), name=f"keeper-{self.name}", daemon=True
            )
            self._keeper = (thread, stop)
            thread.start()

    def _stop_keeper(self) -> threading.Thread | None:
        """End the keeper (at once: it sends nothing more); returns its thread, for ``close`` to join."""
        if self._keeper is None:
            return None
        thread, stop = self._keeper
        self._keeper = None
        stop.set()
        with self._work:
            self._work.notify_all()
        return thread

    def _submit(self, fn: Callable[..., Any], *args: Any) -> concurrent.futures.Future[Any]:
        """Hand ``fn`` to the worker (any thread); the keeper sees it queued until it is done."""
        with self._work:
            future = self._worker.submit(fn, *args)
            self._queued += 1
        future.add_done_callback(self._done_in_worker)
        return future

    def _done_in_worker(self, _future: concurrent.futures.Future[Any]) -> None:
        with self._work:
            self._queued -= 1
            self._work.notify_all()

    def _keep_alive(self, interval: float, stop: threading.Event) -> None:
        """The keeper thread: a ``keepalive`` once ``interval`` (drone s) passed since the last command sent.

        A thread, not a task on the event loop: the loop may be busy for a moment (a schedule
        computed, a frame encoded, a host short of CPU), and at a time factor of 50 a third of a
        second of it is 15 s of drone time, the Tello's auto-land. While the worker has a command
        (a motion, most often), the keepalive waits for it (one worker: never during a motion);
        once it is done, the flight has a tenth of the interval to queue its next command, which
        makes a keepalive needless. The worker sends it only if still due when its turn comes. A
        lost reply is not an error here: a drone that is gone is noticed by its state going stale,
        by whatever the flight does next.
        """
        clock = self.clock
        grace = clock.real_s(interval * 0.1)
        while not stop.is_set():
            sent = self._sent_at if self._sent_at is not None else clock.now()
            delay = sent + interval - clock.now()
            if delay > 0:
                stop.wait(min(clock.real_s(delay), 0.05 + clock.real_s(delay) / 2))  # (a held clock: look again)
                continue
            with self._work:
                busy = self._queued > 0
                if busy:
                    self._work.wait_for(lambda: not self._queued or stop.is_set(), timeout=clock.real_s(interval))
            if busy:
                stop.wait(grace)
                continue  # looked at again: a command sent meanwhile puts the keepalive off
            try:
                queued = self._submit(self._keepalive_if_due, interval)
            except RuntimeError:
                return  # the worker was shut down: the drone is closed
            with contextlib.suppress(Exception):
                queued.result()

    def _keepalive_if_due(self, interval: float) -> None:
        """In the worker: a ``keepalive`` if nothing was sent for ``interval`` (a little early is fine)."""
        if self._keeper is None:
            return  # told to land (or closed) meanwhile: not kept alive any more
        if self._sent_at is not None and self.clock.now() - self._sent_at < interval * 0.98:
            return
        self.keepalives += 1
        self._send("keepalive", self._reply_timeout())

    async def _command(self, command: str, wait: ReplyWait) -> str:
        """Send ``command`` through the worker; raise ``DroneUnresponsive`` if the state goes stale meanwhile."""
        self._loop = asyncio.get_running_loop()
        future = asyncio.wrap_future(self._submit(self._send, command, wait, self.clock.now()))
        bound = wait.later(2.0 + self.response_timeout)  # (the worker's own wait, a resync, the queue)
        began = self.clock.now()
        while True:
            await asyncio.wait({future}, timeout=self._until_stale())
            # (Looked at before the bounds: an event loop that was blocked wakes with the timeout
            # and the worker's reply both due, and a reply that came in time is a reply.)
            if future.done():
                return future.result()
            if self._latest is not None and self.latest() is None:
                _abandoned(future)
                raise DroneUnresponsive(f"{self.name}: no state for {self.stale_after_s:g} s during {command!r}")
            if self._expired(bound, began):
                _abandoned(future)
                raise DroneUnresponsive(f"{self.name}: {command!r} did not return within {bound}")

    def _reply_timeout(self) -> ReplyWait:
        """A query's or a setting's reply wait: ``response_timeout`` (real s), but no longer than the
        reply budget in drone time (at x50, 0.27 s of real time: the link answers in ms). In the air
        for the auto-land; on the ground (at least ``GROUND_REPLY_FLOOR_S`` of real time) for the
        shared schedule: a takeoff held back by a lost reply holds every part ordered after it,
        and at x50 one lost ``command`` reply (3 s) was 150 drone s, which a drone already in the
        air spent waiting for it, landing below its reserve (the charging example's second slot).
        At x1 (real Tellos) both are ``response_timeout``."""
        if self._keeper is None:
            return ReplyWait(drone_s=REPLY_BUDGET_S, real_min_s=GROUND_REPLY_FLOOR_S, real_max_s=self.response_timeout)
        return ReplyWait(drone_s=REPLY_BUDGET_S, real_max_s=self.response_timeout)

    async def _asked(self, command: str, timeout: ReplyWait) -> str:
        """A query's or a setting's reply, asked once more if the first one was lost.

        A Tello's link loses replies now and then (DJI support: "a high probability of packet loss
        ... some commands do not return", dji-sdk/Tello-Python #85). Reading or setting again does
        nothing twice, so one lost reply is not a silent drone; a motion is never resent (``_motion``).
        The second ask only while the drone's state is fresh (or before the first state packet).
        """
        sent = self.clock.now()
        reply = await self._command(command, timeout)
        if reply.startswith(ABORTED) and not self._abandon.is_set():
            self._waited_out(self.clock.now() - sent)
            if self._latest is None or self.latest():
                self.lost_replies.append(command)
                reply = await self._command(command, timeout)
        return reply

    def _waited_out(self, seconds: float) -> None:
        """A reply the flight waited for in vain for ``seconds`` (drone s): hovering in no plan, if in
        the air (``reply_lost_s``); the command after it is then behind no other lost wait."""
        if self._keeper is not None:
            self.reply_lost_s += max(0.0, seconds)
        self._lost_since = None

    async def _control(self, command: str, timeout: ReplyWait | None = None) -> None:
        timeout = timeout or self._reply_timeout()
        reply = await self._asked(command, timeout)
        if reply.startswith(ABORTED):
            raise DroneUnresponsive(f"{self.name}: no reply to {command!r} within {timeout}")
        if reply.strip().lower() != "ok":
            raise DroneError(f"{self.name}: {command!r} refused: {reply!r}")

    async def _query(self, command: str, parse: Callable[[str], Any]) -> Any:
        """A read command; a reply that does not parse (a late ``ok`` of an earlier motion) is skipped."""
        timeout = self._reply_timeout()
        reply = await self._asked(command, timeout)
        began = self.clock.now()
        while True:
            if reply.startswith(ABORTED):
                raise DroneUnresponsive(f"{self.name}: no reply to {command!r}")
            try:
                return parse(reply)
            except ValueError:
                pass
            responses = self._mailbox.responses
            while not responses:
                if self._expired(timeout, began):
                    raise DroneError(f"{self.name}: {command!r} answered {reply!r}")
                await asyncio.sleep(0.02)
            reply = responses.pop(0).decode("utf-8", errors="replace").strip()

    async def _motion(self, command: str, distance_cm: float, speed_cm_s: float) -> None:
        """Send a motion once. If its reply is lost but the drone still answers, it is not resent.

        A motion longer than ``LONGEST_SILENCE_S`` (drone seconds) is refused before it is sent:
        the drone would hear nothing for that long (the caller splits it into shorter ones).
        """
        drone_s = distance_cm / max(speed_cm_s, 1.0)
        if drone_s > LONGEST_SILENCE_S:
            raise DroneError(
                f"{self.name}: {command!r} would take {drone_s:.1f} s, longer than {LONGEST_SILENCE_S:g} s "
                "without a command (a Tello auto-lands after 15 s); split it; not sent"
            )
        # Half the motion again + 5 s for a slow drone, within the reply budget (drone seconds).
        drone_timeout = max(drone_s + 1.0, min(drone_s * 1.5 + 5.0, REPLY_BUDGET_S))
        # Without a clock that a stalled host holds, 0.1 s of real time past the motion's end for a
        # busy host (binding only when accelerated; at x200 it outlasts the auto-land, so a fleet
        # clock does without it).
        floor = 0.0 if self.clock.holds else self.clock.real_s(drone_s) + 0.1
        timeout = ReplyWait(drone_s=drone_timeout, real_min_s=floor)
        sent = self.clock.now()
        reply = await self._command(command, timeout)
        if self._abandon.is_set():
            raise DroneError(f"{self.name}: {command!r} abandoned (emergency or close)")
        if reply.startswith(ABORTED):
            self._waited_out(self.clock.now() - sent - drone_s)  # (the motion itself is in the plan)
            await self._query("battery?", int)  # raises DroneUnresponsive if the drone is gone
            self.lost_replies.append(command)
            log.warning(
                "%s: the reply to %r was lost; the drone answers, so the move is not resent", self.name, command
            )
            return
        if reply.strip().lower() != "ok":
            raise DroneError(f"{self.name}: {command!r} refused: {reply!r}")

    # ------------------------------------------------------------------ the interface
    async def connect(self) -> None:
        """SDK mode, then ``port <state> <video>`` naming ports already bound (the video port's grabber
        is bound here, started with the stream), then the first state packet."""
        self._loop = asyncio.get_running_loop()
        if self._reserved_video is None and self._grabber is None:
            with contextlib.suppress(DroneError):  # (a port another program holds: the stream fails, not the drone)
                self._reserved_video = self._bind_video()
        await self._control("command")
        await self._control(f"port {self.link.state_port} {self.video_port}")
        deadline = time.monotonic() + 3.0
        while self.latest() is None:
            if time.monotonic() > deadline:
                raise DroneUnresponsive(f"{self.name}: no state packet on port {self.link.state_port} within 3 s")
            await asyncio.sleep(0.05)

    async def set_speed(self, speed_cm_s: int) -> None:
        await self._control(f"speed {_in_range('speed', speed_cm_s, 10, 100)}")

    async def takeoff(self) -> None:
        self._start_keeper()  # from the takeoff command on, the drone must hear from us
        await self._motion("takeoff", 100.0, 40.0)

    async def height_cm(self) -> int:
        """Height above the floor from the time-of-flight sensor (``tof?``, e.g. ``801mm``), asked now.

        A query, not the next state packet: state comes at 10 Hz of real time, which at a time
        factor of 50 is up to 5 s of drone time to wait (hovering).
        """
        return await self._query("tof?", lambda reply: round(int(reply.removesuffix("mm")) / 10))

    async def move(self, x_cm: int, y_cm: int, z_cm: int, speed_cm_s: int) -> None:
        x, y, z = (_in_range(axis, v, -500, 500) for axis, v in (("x", x_cm), ("y", y_cm), ("z", z_cm)))
        speed = _in_range("speed", speed_cm_s, 10, 100)
        if all(abs(v) <= 20 for v in (x, y, z)):
            raise DroneError(f"{self.name}: go {x} {y} {z}: at least one of |x|, |y|, |z| must exceed 20 cm")
        await self._motion(f"go {x} {y} {z} {speed}", math.sqrt(x * x + y * y + z * z), speed)

    async def move_by_pad(self, x_cm: int, y_cm: int, z_cm: int, speed_cm_s: int, pad: int) -> None:
        """``go x y z speed m<pad>``: to (x, y, z) in the frame of mission pad ``pad``, which must be in sight.

        Its length is not known here (the drone measures it from the pad): the reply's bound is
        that of a way from anywhere a pad is recognised (``PAD_REACH_CM``) to the point.
        """
        x, y, z = (_in_range(axis, v, -500, 500) for axis, v in (("x", x_cm), ("y", y_cm), ("z", z_cm)))
        speed = _in_range("speed", speed_cm_s, 10, 100)
        if all(abs(v) <= 20 for v in (x, y, z)):
            raise DroneError(f"{self.name}: go {x} {y} {z} m{pad}: at least one of |x|, |y|, |z| must exceed 20 cm")
        await self._motion(f"go {x} {y} {z} {speed} m{_in_range('pad', pad, 1, 8)}",
                           math.sqrt(x * x + y * y + z * z) + PAD_REACH_CM, speed)  # fmt: skip

    async def mission_pads(self, on: bool) -> None:
        """``mon`` and ``mdirection 0`` (the downward camera looks for pads), or ``moff``."""
        if on:
            await self._control("mon")
            await self._control("mdirection 0")
        else:
            await self._control("moff")

    async def up(self, cm: int, speed_cm_s: float = 10.0) -> None:
        await self._motion(f"up {_in_range('up', cm, 20, 500)}", cm, speed_cm_s)

    async def down(self, cm: int, speed_cm_s: float = 10.0) -> None:
        await self._motion(f"down {_in_range('down', cm, 20, 500)}", cm, speed_cm_s)

    async def hover(self, seconds: float) -> None:
        """Hover for ``seconds`` of drone time (on the drone's clock); the keeper keeps it alive."""
        end = self.clock.now() + seconds
        while (remaining := end - self.clock.now()) > 0:
            await asyncio.sleep(min(max(self.clock.real_s(remaining), 0.002), self._until_stale()))
            if self.latest() is None:
                raise DroneUnresponsive(f"{self.name}: no state for {self.stale_after_s:g} s while hovering")

    # ------------------------------------------------------------------ the camera
    async def start_video(self, downward: bool = True) -> FrameGrabber:
        """Switch to the downward camera (or the forward one) and start the stream into a grabber.

        The grabber binds this drone's video port first, so that no datagram of the stream is
        sent to a closed port. Starting it again only switches the camera.
        """
        if self._grabber is None:
            grabber, self._reserved_video = self._reserved_video or self._bind_video(), None
            self._grabber = grabber.start()
        await self._control(f"downvision {1 if downward else 0}")
        await self._control("streamon")
        return self._grabber

    def _bind_video(self) -> FrameGrabber:
        """A grabber bound to this end's video port (0: a free one, which becomes the port from then on)."""
        try:
            grabber = FrameGrabber(self.video_port, name=self.name)
        except OSError as exc:
            raise DroneError(f"{self.name}: cannot bind the video port {self.video_port}: {exc}") from None
        self.video_port = grabber.port
        return grabber

    async def frame_after(self, since: float, timeout: float) -> Frame | None:
        """The first frame that arrived after ``since`` (``time.monotonic()``), within ``timeout`` real s.

        None without video or if none comes in time; a frame that arrived at ``since`` or earlier is
        never the answer.
        """
        grabber = self._grabber
        if grabber is None:
            return None
        return await grabber.next_after(since, timeout)

    def video(self) -> dict[str, Any] | None:
        """The grabber's counters and the age (real s) of its newest frame; None without video."""
        grabber = self._grabber
        if grabber is None:
            return None
        latest = grabber.latest()
        return {**grabber.stats.to_json(), "age_s": None if latest is None else time.monotonic() - latest.arrived}

    async def stop_video(self) -> None:
        """``streamoff`` (a lost reply is no error: the stream is ours to ignore) and close the grabber."""
        grabber, self._grabber = self._grabber, None
        if grabber is None:
            return
        with contextlib.suppress(DroneError):
            await self._control("streamoff")
        await asyncio.to_thread(grabber.stop)

    async def land(self) -> None:
        """Land. Once asked to, the drone is not kept alive any more, whether the ``ok`` comes or not:
        a drone that does not answer lands by itself 15 s later rather than hover on our keepalives."""
        state = self.latest()
        height = state.height_cm if state is not None else 100
        try:
            await self._motion("land", max(height, 20), 40.0)
        finally:
            self._stop_keeper()

    async def query(self, command: str) -> str:
        """A read command (``sdk?``, ``sn?``): the reply text."""
        return await self._query(command, lambda reply: reply if reply and reply.lower() != "ok" else _bad(reply))

    async def land_now(self) -> None:
        """Land at once (land-all): ``stop`` and ``land`` go out directly, ahead of the worker, which is abandoned."""
        self._abandon.set()
        self._stop_keeper()
        self._sent("stop")
        self._sent("land")

    async def wait_landed(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while (state := self.latest()) is None or state.height_cm > 0:
            if time.monotonic() > deadline:
                raise DroneUnresponsive(f"{self.name}: still not down after {timeout:g} s")
            await asyncio.sleep(0.02)

    async def emergency(self) -> None:
        """Motors off at once: sent directly, ahead of anything queued in the worker (which is abandoned)."""
        self._stop_keeper()
        self._sent("emergency")
        self._abandon.set()

    async def battery(self) -> int:
        state = self.latest()
        if state is not None:
            return state.battery
        return await self._query("battery?", int)

    async def close(self) -> None:
        keeper = self._stop_keeper()
        self._abandon.set()
        if keeper is not None:
            await asyncio.to_thread(keeper.join, 1.0)  # it ends at once, or after a reply wait it abandons
        grabber, self._grabber = self._grabber, None
        if grabber is not None:
            with contextlib.suppress(Exception):  # no reply awaited: closing must not wait on the drone
                self._sent("streamoff")
            await asyncio.to_thread(grabber.stop)
        if self._reserved_video is not None:
            await asyncio.to_thread(self._reserved_video.stop)
            self._reserved_video = None
        self._worker.shutdown(wait=False, cancel_futures=True)
        self.link.forget(self.address, self._mailbox)
        tello_module.drones.pop(self.host, None)


def _abandoned(future: asyncio.Future) -> None:
    """A command given up on while the worker still runs it: its outcome, when it comes, is read
    (and dropped) rather than reported at exit as an exception nobody retrieved."""
    future.add_done_callback(lambda f: f.cancelled() or f.exception())


def _bad(reply: str) -> str:
    raise ValueError(reply)


def _in_range(name: str, value: Any, low: int, high: int) -> int:
    number = int(value)
    if number != value:
        raise DroneError(f"{name} {value!r}: not a whole number of cm")
    if not low <= number <= high:
        raise DroneError(f"{name} {number}: must be within {low}..{high}")
    return number
