"""Drone time: real time x the time factor, and in an emulated fleet one clock that holds when a process stalls.

Every bound that stands for something the drone does (a motion, a hover, the 15 s auto-land, a
reply budget in the air) is on drone time. With a fixed factor, a host that cannot keep the pace
turns a stalled process into an expired bound: at x50, an agent that gets no CPU for 0.3 s has
left its drone silent for 15 drone seconds. So the emulator owns the fleet's clock
(``SharedClock.create``) and every agent process of the fleet follows it (``SharedClock.attach``):

* the clock lives in a small file mapped into each process (``mmap``; ``CLOCK_MONOTONIC`` is
  one clock for every process of the machine): the owner's anchor (real instant, drone time),
  the factor, and ``valid_until``, the real instant up to which drone time may flow;
* each participant (an agent process; the owner by its own ticks) writes a heartbeat from its
  event loop every ``BEAT_S``; the owner, as often, lets time flow to ``GRACE_S`` past the
  oldest heartbeat (less at high factors: ``GRACE_DRONE_S``). A process that stalls (no CPU,
  SIGSTOP) stops its heartbeats, and drone time stops for everyone a grace later; when it
  beats again, time goes on from where it stood. The emulator stalling stops its ticks: the
  same. The factor achieved drops; no bound of drone time expires because of the host;
* a participant silent for ``DROP_S`` no longer holds time (an agent killed or frozen on
  purpose must not stop the world: its drone's own failsafe is then on the drone's clock).

Real Tellos have no shared clock: ``FixedClock`` with factor 1. An emulator and its agents
started by hand (no ``--clock``) use ``FixedClock`` at the factor given, as before.

The file: a header ``<8s Q Q d d I I`` (magic, version, the latest write's number, factor, the
factor achieved over the last ``SAMPLE_S``, slots, the owner's pid), two copies of the anchors
``<Q d d d d d d`` (the write's number, anchor real, anchor drone, valid until, the previous
anchor's three) of which the latest write's number modulo 2 is the current one (the owner writes
the other copy, then the number: a reader never waits for an owner stopped mid-write), then per
slot a pid and a heartbeat (``<q q``: monotonic nanoseconds; 0 free, -1 ended).
"""

from __future__ import annotations

import asyncio
import mmap
import os
import statistics
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

BEAT_S = 0.02
"""Real seconds between two heartbeats of a participant's event loop (and two of the owner's
updates), at most."""
GRACE_S = 0.1
"""Real seconds drone time runs past the oldest heartbeat, at most: a loop a little late holds nothing."""
GRACE_DRONE_S = 2.0
"""...and drone seconds, at most: a stalled agent's drone must be far from its 15 s auto-land when
time stops (at x50 the grace is 0.04 s of real time; beats and ticks come twice as often)."""
DROP_S = 2.0
"""A participant silent this long (real s) no longer holds time: killed or frozen, not slow."""
OWNER_GONE_S = 5.0
"""Real seconds without the owner's word after which time flows again for its readers: an emulator
that ended or died must not hold its agents' waits for ever (a SIGSTOP of a few seconds does)."""
SAMPLE_S = 1.0
"""Real seconds over which the owner measures the factor achieved."""

_MAGIC = b"SSCLOCK1"
_HEADER = struct.Struct("<8sQQddII")
_COPY = struct.Struct("<Qdddddd")
_VERSION = 2
_LATEST_AT = 16
_ACHIEVED_AT = 32
_ANCHORS_AT = _HEADER.size
_SLOTS_AT = _HEADER.size + 2 * _COPY.size
_SLOT = struct.Struct("<qq")
_ENDED = -1


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists (a killed participant holds no time; a stopped one does)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # (it exists, owned by another user)
    return True


class ClockError(RuntimeError):
    """A clock file that is missing, not a clock, or has no such slot."""


class Clock:
    """Drone seconds (``now``), and waits on them. This base is real time x a fixed factor."""

    def __init__(self, factor: float = 1.0, epoch: float | None = None) -> None:
        if not factor > 0:
            raise ValueError(f"time factor must be positive, not {factor}")
        self.factor = float(factor)
        self.epoch = time.monotonic() if epoch is None else epoch

    def now(self) -> float:
        """Drone seconds since the clock's epoch."""
        return self.at(time.monotonic())

    def at(self, real_s: float) -> float:
        """Drone time at the real instant ``real_s`` (``time.monotonic()``; a recent one)."""
        return (real_s - self.epoch) * self.factor

    def real_s(self, drone_s: float) -> float:
        """Real seconds ``drone_s`` should take at the factor asked (an estimate: look again after)."""
        return drone_s / self.factor

    async def sleep_until(self, drone_t: float) -> None:
        """Until drone time ``drone_t``: however long the host holds time meanwhile."""
        while (left := drone_t - self.now()) > 0:
            await asyncio.sleep(max(left / self.factor, 0.002))

    async def sleep(self, drone_s: float) -> None:
        await self.sleep_until(self.now() + drone_s)

    async def event_or(self, event: asyncio.Event, drone_t: float) -> bool:
        """Until ``event`` is set (True) or drone time ``drone_t`` (False): a bound on drone time
        that a held clock lengthens (looked at once a second of real time at least).

        True as soon as the event was set, even if another waiter of the same event cleared it
        before this one ran: several drones of one process wait on one gate's event, and each
        clears it before it looks again (re-reading ``is_set`` here lost their wake-ups).
        """
        while not event.is_set():
            left = drone_t - self.now()
            if left <= 0:
                return False
            try:
                await asyncio.wait_for(event.wait(), min(1.0, max(left / self.factor, 0.002)))
            except TimeoutError:
                continue
            return True
        return True

    async def wait_progress(
        self, event: asyncio.Event, done: Callable[[], bool], progress: Callable[[], int], timeout: float
    ) -> bool:
        """Until ``done()`` (True), or ``timeout`` drone seconds with no progress (False).

        ``event`` is set whenever something changed; ``progress()`` counts what moves the wait
        on (drones ahead landed, members' trips ended): each step starts the bound again, so a
        long wait made of many short steps (waves of a large fleet) is not cut off at its start's
        bound, and a stalled one still ends.
        """
        deadline, seen = self.now() + timeout, progress()
        while not done():
            event.clear()
            if not done() and not await self.event_or(event, deadline):
                return False
            if progress() > seen:
                deadline, seen = self.now() + timeout, progress()
        return True

    def wait_until(self, drone_t: float, stop: threading.Event | None = None, poll_s: float = 0.05) -> bool:
        """In a thread: until drone time ``drone_t`` (True) or ``stop`` is set (False)."""
        while (left := drone_t - self.now()) > 0:
            real = min(max(left / self.factor, 0.001), poll_s)
            if stop is not None:
                if stop.wait(real):
                    return False
            else:
                time.sleep(real)
        return True

    def achieved(self) -> float | None:
        """The factor achieved lately (the owner's measure), or None where nothing holds time."""
        return None

    @property
    def holds(self) -> bool:
        """Whether a stalled process holds this clock (then no real-time margin is needed for one)."""
        return False


class FixedClock(Clock):
    """Real time x a fixed factor: a real Tello (1), or an emulated drone without a shared clock."""


@dataclass
class _Anchor:
    real: float
    drone: float
    valid_until: float


@dataclass
class ClockSamples:
    """What the owner measured: the factor achieved over each ``SAMPLE_S``, and time held."""

    requested: float
    samples: list[float] = field(default_factory=list)
    held_s: float = 0.0
    """Real seconds during which drone time stood still."""

    def summary(self) -> dict[str, float | None]:
        """``results.json``'s ``time_factor``: requested, achieved median and minimum."""
        return {
            "requested": self.requested,
            "achieved_median": statistics.median(self.samples) if self.samples else None,
            "achieved_min": min(self.samples) if self.samples else None,
            "held_s": round(self.held_s, 3),
        }


class SharedClock(Clock):
    """The fleet's clock in a file: one owner (the emulator) moves it, participants hold it."""

    def __init__(self, path: Path, mm: mmap.mmap, slot: int | None, owner: bool) -> None:
        magic, version, _latest, factor, _achieved, slots, owner_pid = _HEADER.unpack_from(mm, 0)
        if magic != _MAGIC or version != _VERSION or len(mm) < _SLOTS_AT + slots * _SLOT.size:
            raise ClockError(f"{path}: not a swarmsense clock")
        super().__init__(factor, epoch=0.0)
        self.path, self._mm, self.slot, self.owner, self.slots = path, mm, slot, owner, slots
        self._owner_pid = owner_pid
        self._owner_dead = False
        """Set once the owner's process is seen gone: time flows again at once, not after OWNER_GONE_S."""
        self._seq = 0
        self._now_anchor = _Anchor(0.0, 0.0, 0.0)
        self._before = _Anchor(0.0, 0.0, 0.0)
        self.samples = ClockSamples(factor)
        self._sampled = (time.monotonic(), 0.0)
        self.grace_s = min(GRACE_S, GRACE_DRONE_S / factor)
        """Real seconds time runs past the oldest heartbeat."""
        self.beat_s = min(BEAT_S, self.grace_s / 2)
        """Real seconds between two heartbeats (and two of the owner's ticks)."""

    @property
    def holds(self) -> bool:
        return True

    # ------------------------------------------------------------------ making and joining
    @classmethod
    def create(cls, path: Path, factor: float, slots: int) -> SharedClock:
        """The owner's clock: a new file of ``slots`` participants, drone time 0 now."""
        if not factor > 0:
            raise ValueError(f"time factor must be positive, not {factor}")
        size = _SLOTS_AT + slots * _SLOT.size
        path.parent.mkdir(parents=True, exist_ok=True)
        now = time.monotonic()
        grace = min(GRACE_S, GRACE_DRONE_S / factor)
        first = bytearray(size)
        _HEADER.pack_into(first, 0, _MAGIC, _VERSION, 0, factor, 0.0, slots, os.getpid())
        _COPY.pack_into(first, _ANCHORS_AT, 0, now, 0.0, now + grace, now, 0.0, now + grace)
        # Whole before it has its name: a reader that finds the file finds a clock (one attaching
        # while the file was zero-filled, then packed, was refused: "not a swarmsense clock").
        partial = path.with_name(f".{path.name}.{os.getpid()}")
        partial.write_bytes(first)
        os.replace(partial, path)
        fd = os.open(path, os.O_RDWR)
        try:
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        clock = cls(path, mm, None, owner=True)
        clock._now_anchor = _Anchor(now, 0.0, now + grace)
        clock._before = clock._now_anchor
        clock._sampled = (now, 0.0)
        return clock

    @classmethod
    def attach(cls, path: Path, slot: int | None) -> SharedClock:
        """A participant's view (``slot``: its heartbeat's place; None: read only, holds nothing)."""
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError as exc:
            raise ClockError(f"clock file {path}: {exc.strerror}") from None
        try:
            size = os.fstat(fd).st_size
            if size < _HEADER.size:
                raise ClockError(f"{path}: not a swarmsense clock")
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        clock = cls(path, mm, slot, owner=False)
        if slot is not None:
            if not 0 <= slot < clock.slots:
                raise ClockError(f"{path}: no slot {slot} (the clock has {clock.slots})")
            clock._put(clock._slot_at(slot), _SLOT.pack(os.getpid(), time.monotonic_ns()))
        return clock

    def _put(self, at: int, data: bytes) -> None:
        """Write ``data`` at ``at`` as one copy. Not ``struct.pack_into``: it zero-fills the target
        first, and an owner preempted between the two left the latest write's number at 0 for a
        reader (a stress test beside two CPU hogs: "changed under every one of 1000 reads")."""
        self._mm[at : at + len(data)] = data

    def _slot_at(self, slot: int) -> int:
        return _SLOTS_AT + slot * _SLOT.size

    # ------------------------------------------------------------------ reading
    def _read(self) -> tuple[_Anchor, _Anchor]:
        seen = []
        for _ in range(1000):  # again only if the owner wrote meanwhile (microseconds: it does not stop a read)
            number = self._latest_write()
            copy = _COPY.unpack_from(self._mm, _ANCHORS_AT + (number % 2) * _COPY.size)
            again = self._latest_write()
            if copy[0] == number and again == number:
                return _Anchor(copy[1], copy[2], copy[3]), _Anchor(copy[4], copy[5], copy[6])
            seen.append((number, copy[0], again))
        raise ClockError(f"{self.path}: the clock changed under every one of 1000 reads: {seen[:3]} ... {seen[-3:]}")

    def _latest_write(self) -> int:
        return int(struct.unpack_from("<Q", self._mm, _LATEST_AT)[0])

    def at(self, real_s: float) -> float:
        now, before = (self._now_anchor, self._before) if self.owner else self._read()
        if real_s >= now.real:
            # An owner silent for OWNER_GONE_S (its emulator ended or died) holds time no more:
            # every wait on this clock must still end, and the drones' state goes stale.
            gone = max(0.0, real_s - now.valid_until - self._owner_wait(real_s - now.valid_until))
            return now.drone + self.factor * (max(now.real, min(real_s, now.valid_until)) - now.real + gone)
        if real_s >= before.valid_until:
            return now.drone  # (in a stretch of held time before the anchor)
        return before.drone + self.factor * (max(before.real, real_s) - before.real)

    # ------------------------------------------------------------------ a participant
    def _owner_wait(self, stale_s: float) -> float:
        """How long time stays held for an owner silent ``stale_s``: ``OWNER_GONE_S``, or nothing
        once its process is gone (a launcher killed takes its emulator with it: its agents must
        land and end at once, not after five seconds of a clock that stands still)."""
        if not self._owner_dead and stale_s > self.grace_s and self._owner_pid and not self.owner:
            self._owner_dead = not _alive(self._owner_pid)
        return 0.0 if self._owner_dead else OWNER_GONE_S

    def beat(self) -> None:
        if self.slot is not None:
            self._put(self._slot_at(self.slot) + 8, struct.pack("<q", time.monotonic_ns()))

    def end(self) -> None:
        """This participant holds time no more (it is ending)."""
        if self.slot is not None:
            self._put(self._slot_at(self.slot) + 8, struct.pack("<q", _ENDED))

    async def beating(self) -> None:
        """The participant's heartbeat, from its event loop (a loop that stalls holds time)."""
        try:
            while True:
                self.beat()
                await asyncio.sleep(self.beat_s)
        finally:
            self.end()

    # ------------------------------------------------------------------ the owner
    def _oldest_beat(self, now: float) -> float:
        oldest = now
        for pid, beat_ns in _SLOT.iter_unpack(self._mm[_SLOTS_AT : _SLOTS_AT + self.slots * _SLOT.size]):
            if beat_ns <= 0:
                continue  # free, or ended
            beat = beat_ns / 1e9
            if now - beat < DROP_S and (now - beat < self.grace_s or _alive(pid)):
                oldest = min(oldest, beat)
        return oldest

    def tick(self) -> None:
        """The owner's update: time flows to ``GRACE_S`` past the oldest heartbeat (own ticks included)."""
        now = time.monotonic()
        anchor = self._now_anchor
        if now > anchor.valid_until:  # time stood still since ``valid_until``: go on from there
            held = self.at(now)  # (the held value, and what flowed if it was gone for OWNER_GONE_S)
            self.samples.held_s += now - anchor.valid_until
            self._before, anchor = anchor, _Anchor(now, held, now)
        anchor.valid_until = max(anchor.valid_until, self._oldest_beat(now) + self.grace_s)
        self._now_anchor = anchor
        self._write()
        self._sample(now)

    def _write(self) -> None:
        """The other copy, then the latest write's number: readers use the finished copy meanwhile."""
        a, b = self._now_anchor, self._before
        self._seq += 1
        at = _ANCHORS_AT + (self._seq % 2) * _COPY.size
        self._put(at, _COPY.pack(self._seq, a.real, a.drone, a.valid_until, b.real, b.drone, b.valid_until))
        self._put(_LATEST_AT, struct.pack("<Q", self._seq))

    def _sample(self, now: float) -> None:
        since, drone_then = self._sampled
        if now - since >= SAMPLE_S:
            drone_now = self.at(now)
            achieved = round((drone_now - drone_then) / (now - since), 2)
            self.samples.samples.append(achieved)
            self._sampled = (now, drone_now)
            self._put(_ACHIEVED_AT, struct.pack("<d", achieved))

    def achieved(self) -> float | None:
        if self.owner:
            return self.samples.samples[-1] if self.samples.samples else None
        value = struct.unpack_from("<d", self._mm, _ACHIEVED_AT)[0]
        return value if value > 0 else None

    async def ticking(self) -> None:
        """The owner's updates, from its event loop (an emulator that stalls holds time too)."""
        while True:
            self.tick()
            await asyncio.sleep(self.beat_s)

    def close(self) -> None:
        self._mm.close()
