"""Shared fixtures: the vendored EPOS datasets and the repository's example missions; and the
guard that fails a test whose processes outlive it."""

from __future__ import annotations

import ast
import contextlib
import functools
import os
import random
import shutil
import signal
import subprocess
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent


@functools.cache
def parsed(path: Path) -> ast.Module:
    """A source file's syntax tree, parsed once a session: the house and layout tests walk every
    file of the package several times (never mutate what this returns)."""
    return ast.parse(path.read_text(encoding="utf-8"))


DATA = Path(__file__).resolve().parent / "data"
EXAMPLES = ROOT / "examples"


@pytest.fixture
def world():
    """A loopback block of this test's own (``tests/worlds.py``): its emulated drones' addresses."""
    from worlds import world_of_its_own

    with world_of_its_own() as claimed:
        yield claimed


WORKERS_ENV = "SWARMSENSE_TEST_WORKERS"
"""How many pytest-xdist workers ``-n auto`` starts (default: one per two usable cores, at most 8)."""


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """A worker per two usable cores (at most 8); one on 2 cores. Measured on 2 cores: two or four
    workers kept both cores near 100 % and the accelerated flights then ran short of CPU (hovers
    longer than planned, a drone's keepalive late enough for its 15 s auto-land): docs/benchmarks.md,
    "Worlds apart". ``SWARMSENSE_TEST_WORKERS`` (or ``-n N``) runs more."""
    if os.environ.get(WORKERS_ENV, "").isdigit():
        return max(1, int(os.environ[WORKERS_ENV]))
    cores = len(os.sched_getaffinity(0))
    if config.getoption("markexpr", "").replace(" ", "") == "notslow":
        return min(8, cores)  # the fast tier flies nothing: a worker per core
    return 1 if cores <= 2 else min(8, cores // 2)


MACHINE = "machine"
"""The xdist group of the tests that use what is the machine's own: network namespaces (their names
and subnets), a stock djitellopy program (the Tello's ports 8889 and 8890 on every address), CPU
hogs (whose load is the point): ``@pytest.mark.xdist_group("machine")`` runs them one after another
on one worker, the others beside them. Tests that share a flight their module flies once (a
session-scoped fixture of the module: a worker tears a module's fixtures down whenever its next
test is another module's) are grouped by module the same way (``xdist_group("<module>")``)."""


HEAVY = "heavy"
"""The marker of a test that keeps most of a core busy (a whole launch of ten drones: ~0.65 cores
measured; a wheel built, a fuzzer): it takes ``HEAVY_SLOTS`` of the run's CPU slots. Every other
slow test (a flight of a drone or two, accelerated: its drone time flows while its registrations
and decoders wait for a core) takes one; ``light`` ones (real time, a few drones: they wait, not
compute) and the fast tier none. There are ``SLOTS_PER_CORE`` slots a usable core, so the suite's
emulated worlds never run on a machine short of cores, where an accelerated drone's hover
lengthens with the CPU its agent waits for."""
HEAVY_SLOTS = 4
SLOTS_PER_CORE = 3
LIGHT = "light"
CPU_SLOTS_ENV = "SWARMSENSE_TEST_CPU_SLOTS"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{HEAVY}: keeps a core busy or more (two CPU slots)")
    config.addinivalue_line("markers", f"{LIGHT}: a slow test that waits more than it computes (no CPU slot)")


def cpu_slots() -> int:
    """The run's CPU slots: ``SLOTS_PER_CORE`` per usable core (``SWARMSENSE_TEST_CPU_SLOTS`` overrides)."""
    if os.environ.get(CPU_SLOTS_ENV, "").isdigit():
        return max(1, int(os.environ[CPU_SLOTS_ENV]))
    return SLOTS_PER_CORE * max(1, len(os.sched_getaffinity(0)))


@contextlib.contextmanager
def cpu_share(weight: int = HEAVY_SLOTS):
    """``weight`` of this run's CPU slots (at most all of them), held until the block ends: a lock file
    per slot. A test wanting more than one says so first (a flag file), and those wanting one wait
    while it is up, so a heavy test is not starved by a stream of light ones. Without workers: nothing."""
    import fcntl
    import tempfile

    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None or weight <= 0:
        yield
        return
    base = Path(tempfile.gettempdir()) / f"swarmsense-tests-{run}"
    paths = [base.with_name(f"{base.name}-cpu{k}.lock") for k in range(cpu_slots())]
    weight, wanted = min(weight, len(paths)), base.with_name(f"{base.name}-wanted")
    if weight > 1:
        wanted.touch()
    deadline = time.monotonic() + 3600.0
    while True:
        if weight > 1 or not wanted.exists():
            held = _take(paths, weight, fcntl)
            if held:
                break
        if time.monotonic() > deadline:
            raise RuntimeError("no CPU slot came free in an hour")
        time.sleep(0.05)
    if weight > 1:
        wanted.unlink(missing_ok=True)
    try:
        yield
    finally:
        for handle in held:
            handle.close()


def _take(paths: list[Path], weight: int, fcntl) -> list:
    """``weight`` slots taken at once, or none (what was taken is let go again)."""
    held = []
    for path in paths:
        handle = open(path, "a")  # noqa: SIM115 (held while the test runs)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        held.append(handle)
        if len(held) == weight:
            return held
    for handle in held:
        handle.close()
    return []


@pytest.fixture(autouse=True)
def _cpu(request: pytest.FixtureRequest):
    node = request.node
    weight = HEAVY_SLOTS if node.get_closest_marker(HEAVY) else 0 if node.get_closest_marker(LIGHT) else 1
    if node.get_closest_marker("slow") is None:
        weight = 0
    with cpu_share(weight):
        yield


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test that shares a fixture its module defines (a flight flown once, looked at by many
    tests) must be in an xdist group, or each worker would fly it again: refused at collection."""
    loose = [
        item.nodeid for item in items if _shares_a_module_fixture(item) and not item.get_closest_marker("xdist_group")
    ]
    if loose:
        raise pytest.UsageError("these tests share their module's fixture but no xdist_group: " + ", ".join(loose[:5]))


def _shares_a_module_fixture(item: pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    module = item.nodeid.split("::")[0]
    for name in item.fixturenames:
        definitions = info.name2fixturedefs.get(name) or ()
        if definitions and definitions[-1].scope in ("module", "session") and definitions[-1].baseid.startswith(module):
            return True
    return False


@pytest.fixture(autouse=True, scope="session")
def _pace_file_of_the_tests(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The tests' launches keep their measure of this machine (``swarm.pace``) in a folder of
    their own, never in the user's cache (a test's slowed fleet would warn the user's next launch)."""
    os.environ["SWARMSENSE_PACE"] = str(tmp_path_factory.mktemp("pace") / "pace.json")


@pytest.fixture
def datasets_root(tmp_path: Path) -> Path:
    """A working directory with ``datasets/gaussian`` in it, as the Java EPOS expects."""
    root = tmp_path / "work"
    shutil.copytree(DATA / "datasets", root / "datasets")
    return root


def sigterm_once(
    command: list[str], records: Path, shown: Callable[[list[dict[str, Any]]], bool], limit_s: float = 60.0
) -> tuple[int, str]:
    """Run ``command``; once its ``records`` (a records.jsonl) show what ``shown`` looks for, SIGTERM
    it as an operator would, and wait for its end: (exit code, standard error).

    Bounded: ``limit_s`` for the records (SIGTERM then, seen or not: the test's assertions say what
    was missing), as long again for the end; a process still running is killed. A process that ends
    before it is signalled fails here, with its standard error."""
    from swarmsense.mission.results.records import read_records

    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(int(limit_s * 10)):
            if records.is_file() and shown(read_records(records)):
                break
            assert process.poll() is None, process.communicate()[1][-2000:]
            time.sleep(0.1)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=limit_s)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return process.returncode, stderr


def write_conf(folder: Path, **keys: object) -> Path:
    """An ``epos.properties`` with the reference-run defaults, overridden by ``keys``."""
    settings = {
        "dataset": "gaussian",
        "numSimulations": 1,
        "numIterations": 40,
        "numAgents": 10,
        "numPlans": 16,
        "numChildren": 2,
        "planDim": 100,
        "shuffle": 0,
        "weightsString": '"0.0,0.0"',
        "globalCostFunction": "VAR",
        "scaling": "STD",
        "localCostFunction": "INDEX",
    }
    settings.update(keys)
    path = folder / "epos.properties"
    path.write_text("\n".join(f"{k} = {v}" for k, v in settings.items()) + "\n", encoding="utf-8")
    return path


def make_r4_dataset(root: Path) -> None:
    """``datasets/gaussian-r4``: gaussian agents 0..9 with scores from ``random.seed(12345)``, in file order."""
    source = root / "datasets" / "gaussian"
    target = root / "datasets" / "gaussian-r4"
    target.mkdir()
    rng = random.Random(12345)
    for agent in range(10):
        lines = (source / f"agent_{agent}.plans").read_text(encoding="utf-8").split("\n")
        out = []
        for line in lines:
            if not line.strip():
                continue
            _, values = line.split(":", 1)
            out.append(f"{rng.random():.6f}:{values}")
        (target / f"agent_{agent}.plans").write_text("\n".join(out) + "\n", encoding="utf-8")
    shutil.copy(source / "zero.target", target / "zero.target")


# ---------------------------------------------------------------- processes left behind
SESSION_ENV = "SWARMSENSE_TEST_SESSION"
"""Every process the tests start inherits this variable (through ``launch``, ``ip netns exec``,
a shell script's background jobs): the guard finds them by it, wherever they were reparented."""
LINGER_S = 5.0
"""How long a test's processes get to end after it (a SIGTERM'd agent lands and closes its session)."""


def _marked(marker: bytes) -> dict[int, str]:
    """Living processes (not zombies) whose environment holds ``marker``, with their command lines."""
    found = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if marker not in Path(entry.path, "environ").read_bytes():
                continue
            if Path(entry.path, "stat").read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X"):
                continue
            argv = Path(entry.path, "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        found[int(entry.name)] = argv.strip()
    return found


@pytest.fixture(scope="session")
def _session_marker() -> bytes:
    value = uuid.uuid4().hex
    os.environ[SESSION_ENV] = value
    return f"{SESSION_ENV}={value}".encode()


def _left_over(marker: bytes, before: set[int]) -> str:
    """Wait up to ``LINGER_S`` for the marked processes not in ``before`` to end; kill and name any left."""
    deadline = time.monotonic() + LINGER_S
    while (left := {p: c for p, c in _marked(marker).items() if p not in before}) and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return "; ".join(f"{pid}: {command[:160]}" for pid, command in sorted(left.items()))


@pytest.fixture(autouse=True)
def no_process_outlives_its_test(_session_marker: bytes):
    """Fail a test that leaves a process running, naming it (and end that process)."""
    before = set(_marked(_session_marker))
    yield
    if named := _left_over(_session_marker, before):
        pytest.fail(f"processes started by this test still ran {LINGER_S:g} s after it: {named}")


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """After the last test and every fixture's teardown: nothing the tests started may run on."""
    value = os.environ.get(SESSION_ENV)
    if value is None:
        return
    if named := _left_over(f"{SESSION_ENV}={value}".encode(), set()):
        session.config.get_terminal_writer().line(f"processes started by the tests outlived the session: {named}")
        session.exitstatus = 1
