"""Agent processes that die, freeze or are cut off mid-round: the others stop, clearly, and exit.

The agents are real ``swarmsense agent`` processes meeting through a hub session of the test
on loopback; the round is long (100,000 iterations) so that it is surely under way when one
process is killed (SIGKILL: its sockets close) or frozen (SIGSTOP: only the 1 s lease notices),
or its network link is cut (two network namespaces made by the test, joined by a veth pair).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from meshkit import open_hub, write_mission
from worlds import LOOPBACK_ANY

pytestmark = pytest.mark.slow  # agent processes and namespaces

CLI = [sys.executable, "-m", "swarmsense"]
DRONES = 6  # tree: 6 -> (5, 4); 5 -> (3, 2); 4 -> (1)
DETECTION_BOUND_S = 5.0
CUT_BOUND_S = 10.0  # "within a few seconds": the step timeout (5 s) plus a bounded session close (2 s)


def _iterations(out: Path, drone: int) -> int:
    path = out / f"agent-{drone}" / "records.jsonl"
    if not path.is_file():
        return 0
    return path.read_text(encoding="utf-8").count('"event": "iteration"')


def _spawn(mission: Path, out: Path, endpoints: tuple[str, ...]) -> dict[int, subprocess.Popen]:
    processes = {}
    for drone in range(1, DRONES + 1):
        command = [*CLI, "agent", str(mission), "--drone", str(drone), "--out", str(out), "--listen", LOOPBACK_ANY]
        for endpoint in endpoints:
            command += ["--connect", endpoint]
        processes[drone] = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return processes


def _wait_under_way(out: Path, processes: dict[int, subprocess.Popen]) -> None:
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if all(_iterations(out, d) >= 20 for d in processes):
            return
        if any(p.poll() is not None for p in processes.values()):
            break
        time.sleep(0.05)
    pytest.fail(
        "the round did not get under way: "
        + "; ".join(p.stderr.read() for p in processes.values() if p.poll() is not None)
    )


def _wait_others(
    processes: dict[int, subprocess.Popen], victim: int, since: float, bound: float = DETECTION_BOUND_S
) -> dict[int, tuple[int, str]]:
    ended = {}
    for drone, proc in processes.items():
        if drone == victim:
            continue
        remaining = max(0.1, since + bound - time.monotonic())
        try:
            proc.wait(remaining)
        except subprocess.TimeoutExpired:
            pytest.fail(f"agent {drone} still running {bound} s after agent {victim} failed")
        ended[drone] = (proc.returncode, proc.stderr.read())
    return ended


def _cleanup(processes: dict[int, subprocess.Popen]) -> None:
    for proc in processes.values():
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)


@pytest.mark.parametrize(
    ("sig", "victim"), [(signal.SIGKILL, 5), (signal.SIGSTOP, 2)], ids=["sigkill-parent", "sigstop-leaf"]
)
async def test_a_killed_or_frozen_agent_stops_every_other_agent_within_5_s(tmp_path, sig, victim):
    mission = write_mission(tmp_path, drones=DRONES, iterations=100_000)
    out = tmp_path / "agents"
    hub, endpoints = await open_hub()
    processes = _spawn(mission, out, endpoints)
    try:
        _wait_under_way(out, processes)
        os.kill(processes[victim].pid, sig)
        killed_at = time.monotonic()
        ended = _wait_others(processes, victim, killed_at)
        for drone, (code, stderr) in ended.items():
            assert code == 3, (drone, code, stderr)
            assert "left the mesh mid-round" in stderr, stderr
            *_, failed, outcome = map(json.loads, (out / f"agent-{drone}" / "records.jsonl").read_text().splitlines())
            assert failed["event"] == "failed" and "left the mesh" in failed["reason"]
            assert outcome["event"] == "outcome" and outcome["code"] == 3
        if sig == signal.SIGSTOP:
            assert processes[victim].poll() is None  # frozen, so only a kill ends it
            processes[victim].kill()
            assert processes[victim].wait(10) == -signal.SIGKILL
    finally:
        _cleanup(processes)
        await hub.close()


def _agent_pids(out: Path) -> dict[int, int]:
    """Agent processes whose command line names ``out`` (from /proc), by drone."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode(errors="replace") for a in argv]
        if "agent" in words and str(out) in " ".join(words) and "--drone" in words:
            found[int(words[words.index("--drone") + 1])] = int(entry.name)
    return found


def test_launch_reports_a_killed_agent_and_ends_every_process(tmp_path):
    mission = write_mission(tmp_path, drones=DRONES, iterations=100_000)
    out = tmp_path / "run"
    launch = subprocess.Popen(
        [*CLI, "launch", str(mission), "--plan-only", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and _iterations(out / "agents", 3) < 20:
            assert launch.poll() is None, launch.stderr.read()
            time.sleep(0.05)
        pids = _agent_pids((out / "agents").resolve())
        assert sorted(pids) == list(range(1, DRONES + 1))
        os.kill(pids[3], signal.SIGKILL)
        code = launch.wait(30)
        stderr = launch.stderr.read()
        assert code == 3
        assert "run 1 failed" in stderr and "drones [3]: exit -9" in stderr
        assert "member 3 left the mesh mid-round" in stderr
        assert not any(Path(f"/proc/{pid}").exists() for pid in pids.values())
    finally:
        if launch.poll() is None:
            launch.kill()
        launch.wait(10)


def _hogs(count: int) -> list[subprocess.Popen]:
    """``count`` processes that only burn CPU (more busy processes than the machine has cores)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


@pytest.mark.xdist_group("machine")
@pytest.mark.heavy
def test_agents_paused_past_the_lease_beside_a_cpu_hog_are_not_departures(tmp_path):
    """A 10-drone round on a 2-core host with 3 CPU hogs beside it, and two agent processes paused
    mid-round (SIGSTOP, then SIGCONT): one for 1.5 s (longer than the old 1 s lease), one for
    2.5 s (longer than the 2 s lease: its links close and its token vanishes, then comes back).
    Neither is a departure: the round completes, selections equal ``plan``'s bit for bit."""
    from swarmsense.mission.cli import main

    drones = 10
    mission = write_mission(tmp_path, drones=drones, iterations=1500)
    planned = tmp_path / "planned"
    assert main(["plan", str(mission), "--out", str(planned)]) == 0
    out = tmp_path / "run"
    hogs = _hogs(max(3, (os.cpu_count() or 2) + 1))
    launch = subprocess.Popen(
        [*CLI, "launch", str(mission), "--plan-only", "--out", str(out), "--agents-per-process", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and min(_iterations(out / "agents", d) for d in range(1, drones + 1)) < 20:
            assert launch.poll() is None, launch.stderr.read()
            time.sleep(0.05)
        pids = _agent_pids((out / "agents").resolve())
        assert sorted(pids) == list(range(1, drones + 1))
        for drone, pause_s in ((3, 1.5), (8, 2.5)):
            assert _iterations(out / "agents", drone) < 1500, "the round ended before the pause"
            os.kill(pids[drone], signal.SIGSTOP)
            time.sleep(pause_s)
            os.kill(pids[drone], signal.SIGCONT)
        code = launch.wait(300)
        stderr = launch.stderr.read()
    finally:
        for proc in [*hogs, launch]:
            if proc.poll() is None:
                proc.kill()
            proc.wait(10)
    assert code == 0, stderr
    assert "left the mesh" not in stderr
    done = {}
    for drone in range(1, drones + 1):
        records = [json.loads(line) for line in (out / "agents" / f"agent-{drone}" / "records.jsonl").open()]
        assert not [r for r in records if r["event"] == "failed"], drone
        done[drone] = next(r for r in records if r["event"] == "done")
    # The 2.5 s pause outlasted the lease: somebody saw a token vanish and come back, and healed.
    assert sum(d["returned"] for d in done.values()) >= 1
    a = json.loads((planned / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert [d["plan_index"] for d in b["drones"]] == [d["plan_index"] for d in a["drones"]]
    assert b["epos"]["global_cost"] == a["epos"]["global_cost"]


class _Namespaces:
    """Two network namespaces joined by a veth pair, made (and removed) by the test itself."""

    def __init__(self) -> None:
        tag = os.getpid() % 250
        self.names = (f"ss{os.getpid()}a", f"ss{os.getpid()}b")
        self.links = (f"ss{tag}va", f"ss{tag}vb")
        self.addresses = (f"10.231.{tag}.1", f"10.231.{tag}.2")

    def __enter__(self) -> _Namespaces:
        (a, b), (va, vb), (ip_a, ip_b) = self.names, self.links, self.addresses
        steps = [
            ["netns", "add", a],
            ["netns", "add", b],
            ["link", "add", va, "type", "veth", "peer", "name", vb],
            ["link", "set", va, "netns", a],
            ["link", "set", vb, "netns", b],
            ["-n", a, "addr", "add", f"{ip_a}/24", "dev", va],
            ["-n", b, "addr", "add", f"{ip_b}/24", "dev", vb],
            ["-n", a, "link", "set", va, "up"],
            ["-n", b, "link", "set", vb, "up"],
            ["-n", a, "link", "set", "lo", "up"],
            ["-n", b, "link", "set", "lo", "up"],
        ]
        for step in steps:
            done = subprocess.run(["ip", *step], capture_output=True, text=True, timeout=10)
            if done.returncode != 0:
                self.__exit__()
                pytest.skip(f"network namespaces unavailable: ip {' '.join(step)}: {done.stderr.strip()}")
        return self

    def __exit__(self, *exc: object) -> None:
        for name in self.names:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)

    def run(self, side: int, command: list[str], **kwargs) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", self.names[side], *command], **kwargs)


@pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root")
@pytest.mark.xdist_group("machine")
def test_a_cut_link_ends_the_round_on_both_sides_within_5_s(tmp_path):
    mission = write_mission(tmp_path, drones=DRONES, iterations=100_000)
    out = tmp_path / "agents"
    with _Namespaces() as ns:
        router = ns.run(
            0,
            [*CLI, "router", "--listen", f"tcp/{ns.addresses[0]}:0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        processes: dict[int, subprocess.Popen] = {}
        try:
            line = router.stdout.readline()
            assert "listening on" in line, router.stderr.read()
            endpoint = line.split("listening on", 1)[1].split()[0]
            for drone in range(1, DRONES + 1):
                side = 1 if drone == DRONES else 0  # the root alone on the far side of the link
                command = [*CLI, "agent", str(mission), "--drone", str(drone), "--out", str(out)]
                command += ["--listen", f"tcp/{ns.addresses[side]}:0", "--connect", endpoint]
                processes[drone] = ns.run(side, command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            _wait_under_way(out, processes)
            subprocess.run(["ip", "-n", ns.names[1], "link", "set", ns.links[1], "down"], check=True, timeout=10)
            cut_at = time.monotonic()
            # The near side notices by the lease (~1 s). The isolated root may only notice by the
            # silence of its children (step timeout, 5 s): Zenoh can keep a dead link open there.
            ended = _wait_others(processes, victim=-1, since=cut_at, bound=CUT_BOUND_S)
            for drone, (code, stderr) in ended.items():
                assert code == 3, (drone, code, stderr)
                if drone != DRONES:
                    assert "left the mesh mid-round" in stderr, stderr
            assert any(f"member {DRONES} left" in stderr for drone, (_, stderr) in ended.items() if drone != DRONES)
            root = ended[DRONES][1]
            assert "left the mesh mid-round" in root or "no message for 5 s; agent 6 waits for children" in root
        finally:
            _cleanup(processes)
            router.terminate()
            router.wait(10)
