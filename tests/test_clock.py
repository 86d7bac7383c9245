"""The fleet's drone clock (``drivers/clock.py``): it flows at the factor asked, stands still while a
participant stalls, goes on from where it stood, and a participant gone for good holds it no more."""

from __future__ import annotations

import asyncio
import struct
import subprocess
import sys
import time

import pytest

from swarmsense.drivers import clock as clock_module
from swarmsense.drivers.clock import GRACE_S, ClockError, FixedClock, SharedClock


async def _run(owner: SharedClock, seconds: float) -> None:
    """The owner's ticks for ``seconds`` of real time."""
    ticking = asyncio.create_task(owner.ticking())
    await asyncio.sleep(seconds)
    ticking.cancel()


async def test_drone_time_flows_at_the_factor_and_every_participant_reads_the_same(tmp_path):
    owner = SharedClock.create(tmp_path / "clock", 50.0, 2)
    agent = SharedClock.attach(tmp_path / "clock", 0)
    beating = asyncio.create_task(agent.beating())
    t0, d0 = time.monotonic(), agent.now()
    await _run(owner, 0.6)
    owner.tick()  # (a hold still running is booked)
    flowing = time.monotonic() - t0 - owner.samples.held_s
    # At the factor whenever it flows; a busy host (a loop 40 ms late at x50) holds it for a while,
    # which is the design, so the test counts what was held instead of assuming an idle machine.
    assert flowing > 0.3
    assert (agent.now() - d0) / flowing == pytest.approx(50.0, rel=0.05)
    assert abs(agent.now() - owner.now()) < 50.0 * 0.005  # (the same clock: a few ms apart at most)
    beating.cancel()


async def test_a_stalled_participant_holds_time_and_it_goes_on_from_where_it_stood(tmp_path):
    owner = SharedClock.create(tmp_path / "clock", 50.0, 2)
    agent = SharedClock.attach(tmp_path / "clock", 1)
    agent.beat()  # and then nothing: its loop stalls
    ticking = asyncio.create_task(owner.ticking())
    await asyncio.sleep(0.5)
    held = owner.now()
    assert held <= 50.0 * (GRACE_S + 0.05)  # time ran the grace past its last beat, and stood
    await asyncio.sleep(0.3)
    assert owner.now() == pytest.approx(held, abs=1e-9) and agent.now() == pytest.approx(held, abs=1e-9)
    beating = asyncio.create_task(agent.beating())  # it runs again
    await asyncio.sleep(0.4)
    assert held < owner.now() <= held + 50.0 * 0.45  # on from where it stood: no jump over the stall
    assert owner.samples.held_s > 0.5
    ticking.cancel()
    beating.cancel()


@pytest.mark.slow  # (real timers: the drop time of a silent participant)
async def test_a_participant_that_ended_or_died_holds_no_time_and_one_silent_past_the_drop_holds_no_more(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(clock_module, "DROP_S", 0.4)
    owner = SharedClock.create(tmp_path / "clock", 10.0, 3)
    SharedClock.attach(tmp_path / "clock", 0).end()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])  # a participant that was killed: gone
    dead.wait(10)
    owner._put(owner._slot_at(1), struct.pack("<qq", dead.pid, time.monotonic_ns()))
    await _run(owner, 0.5)
    assert owner.now() > 10.0 * 0.45  # neither held time
    frozen = SharedClock.attach(tmp_path / "clock", 2)  # this process, alive, and silent from now on
    frozen.beat()
    before = owner.now()
    await _run(owner, 1.0)
    # It held time for its drop (0.4 s, from its beat), then time flowed again: ~0.5 of the 1.0 s.
    assert 10.0 * 0.3 < owner.now() - before < 10.0 * 0.8


async def test_the_owner_stalling_holds_time_for_its_readers(tmp_path):
    owner = SharedClock.create(tmp_path / "clock", 50.0, 1)
    reader = SharedClock.attach(tmp_path / "clock", None)
    await _run(owner, 0.2)
    before = reader.now()
    await asyncio.sleep(0.5)  # no ticks: the emulator is stopped
    assert reader.now() - before <= 50.0 * GRACE_S + 0.5
    assert reader.at(time.monotonic() - 0.3) <= reader.now()


def test_a_clock_file_that_is_not_one_is_a_clear_error(tmp_path):
    with pytest.raises(ClockError, match="No such file"):
        SharedClock.attach(tmp_path / "missing", 0)
    (tmp_path / "text").write_text("hello")
    with pytest.raises(ClockError, match="not a swarmsense clock"):
        SharedClock.attach(tmp_path / "text", 0)
    SharedClock.create(tmp_path / "clock", 5.0, 2)
    with pytest.raises(ClockError, match="no slot 2"):
        SharedClock.attach(tmp_path / "clock", 2)
    with pytest.raises(ValueError, match="positive"):
        FixedClock(0.0)


async def test_a_sleep_on_drone_time_lasts_as_long_as_the_clock_stands_still(tmp_path):
    owner = SharedClock.create(tmp_path / "clock", 20.0, 1)
    agent = SharedClock.attach(tmp_path / "clock", 0)
    ticking = asyncio.create_task(owner.ticking())
    agent.beat()  # it beats once: time stops ~0.1 s later, and the sleep of 4 drone s (0.2 s) waits
    sleeping = asyncio.create_task(agent.sleep(4.0))
    await asyncio.sleep(0.5)
    assert not sleeping.done()
    beating = asyncio.create_task(agent.beating())
    await asyncio.wait_for(sleeping, 2.0)
    ticking.cancel()
    beating.cancel()


async def test_an_owner_gone_for_good_holds_its_readers_time_no_more(tmp_path, monkeypatch):
    """An emulator that died must not hold its agents' waits for ever: past ``OWNER_GONE_S`` their
    time flows again (and their drones' state goes stale: a silent drone, handled)."""
    monkeypatch.setattr(clock_module, "OWNER_GONE_S", 0.3)
    owner = SharedClock.create(tmp_path / "clock", 10.0, 1)
    reader = SharedClock.attach(tmp_path / "clock", None)
    await _run(owner, 0.1)
    await asyncio.sleep(0.25)  # gone, but not for long yet: held
    held = reader.now()
    await asyncio.sleep(0.05)
    assert reader.now() == pytest.approx(held, abs=1e-9)
    await asyncio.wait_for(reader.sleep(2.0), 2.0)  # 0.2 s of real time once it flows again


OWNER = """
import asyncio, sys
from pathlib import Path
from swarmsense.drivers.clock import SharedClock
owner = SharedClock.create(Path(sys.argv[1]), 50.0, 4)
async def main():
    ticking = asyncio.create_task(owner.ticking())
    await asyncio.sleep(float(sys.argv[2]))
    ticking.cancel()
asyncio.run(main())
"""
READER = """
import sys, threading, time
from pathlib import Path
from swarmsense.drivers.clock import SharedClock
clock = SharedClock.attach(Path(sys.argv[1]), None)
zeros = [0]
def spin():
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        if clock._latest_write() == 0:
            zeros[0] += 1
        time.sleep(0.0002)
threads = [threading.Thread(target=spin) for _ in range(6)]
[t.start() for t in threads]
[t.join() for t in threads]
print(zeros[0])
"""


@pytest.mark.slow
@pytest.mark.xdist_group("machine")
def test_a_reader_never_sees_the_clock_half_written_beside_cpu_hogs(tmp_path):
    """``struct.pack_into`` zero-fills before it writes: an owner preempted in between (two CPU
    hogs beside it) showed readers the latest write's number as 0 for 1000 reads in a row, and an
    agent died of it in a run of the suite. The owner writes each field as one copy."""
    path = tmp_path / "clock"
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    owner = subprocess.Popen([sys.executable, "-c", OWNER, str(path), "10"])
    readers: list[subprocess.Popen] = []
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (path.is_file() and SharedClock.attach(path, None)._latest_write()):
            time.sleep(0.01)
        readers = [
            subprocess.Popen([sys.executable, "-c", READER, str(path), "8"], stdout=subprocess.PIPE, text=True)
            for _ in range(4)
        ]
        zeros = [int(reader.communicate(timeout=30)[0]) for reader in readers]
        owner.wait(30)
    finally:
        for process in (*hogs, owner, *readers):
            if process.poll() is None:
                process.kill()
            process.wait(10)
    assert zeros == [0, 0, 0, 0]


@pytest.mark.slow
def test_a_clock_whose_owner_process_ended_flows_again_at_once(tmp_path):
    """A launcher killed takes its emulator with it: the agents must land and end at once, not
    after ``OWNER_GONE_S`` of a clock standing still (a test's agents outlived it so)."""
    path = tmp_path / "clock"
    owner = subprocess.Popen([sys.executable, "-c", OWNER, str(path), "0.5"])
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (path.is_file() and SharedClock.attach(path, None)._latest_write()):
            time.sleep(0.01)
        owner.wait(10)
    finally:
        if owner.poll() is None:
            owner.kill()
        owner.wait(10)
    reader = SharedClock.attach(path, None)
    started = time.monotonic()
    asyncio.run(asyncio.wait_for(reader.sleep(20.0), 5.0))  # 0.4 s at x50 once it flows
    assert time.monotonic() - started < 1.5
