"""Faults in combination: seeded runs of the paper's mission, each judged by invariants.

Each run draws from its seed alone: one drone at a time or ten at once, coordinated or greedy
(beta 1), and 1-4 faults at random moments out of every kind the project injects (``launch
--inject``: an agent killed or frozen while planning or flying, a drone that falls silent, lost
replies, a battery draining fast, video lost; and from here: a CPU hog, an operator ``replan`` or
``land-all``, SIGTERM to the launcher). The run is then judged from the files it left (the
emulator's log is the truth):

* no airspace conflict; every drone on the ground at the end;
* no cell sensed with the battery under its reserve;
* every agent's records parse to the last line and end with its ``outcome`` (but a killed agent's),
  whose code is the one its process exited with (the launcher's ``logs/exits.json``);
* ``results.json`` and the report exist when the launch completed;
* ``report --recording`` rebuilds every agent's records byte for byte;
* the exit code is the documented one (0, 4 with a failed drone, 143 after SIGTERM);
* no traceback and no "never retrieved" in any log; no process of the run left.

A run that breaks one is printed with its seed and kept (``--keep DIR`` keeps every run).

``--netns N`` adds N runs of the three-host setup (``deploy/netns-demo.sh``, as root): the link
between site A and the cloud cut for a drawn 2-15 s, a drawn 0-6 s after the last takeoff.
Judged by the demo's own checks (``deploy/netns_check.py``: every agent exited 0, every drone on
the ground, no conflict, the cloud's recording and report whole), and here: no traceback in any
log, no namespace and no process of the run left.

Usage: .venv/bin/python bench/chaos.py [--runs 20] [--seed 1] [--speed 50] [--netns 0] [--json FILE]
[--markdown FILE] [--keep DIR]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rich.console import Console
from rich.progress import track
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper.toml"
NETNS_DEMO = ROOT / "deploy" / "netns-demo.sh"
CLI = [sys.executable, "-m", "swarmsense"]
DRONES = list(range(1, 11))
RESERVE = 15
HOG = "import time\nt = time.time() + 20\nwhile time.time() < t: pass"
"""A CPU hog of 20 s."""


@dataclass
class Draw:
    """What one run flies and suffers: all of it from ``seed``."""

    seed: int
    at_once: bool
    greedy: bool
    inject: list[str] = field(default_factory=list)
    timed: list[tuple[float, str]] = field(default_factory=list)
    """(real seconds after the launch started, what): ``hog``, ``replan``, ``land-all``, ``sigterm``."""


def draw(seed: int) -> Draw:
    rng = random.Random(seed)
    run = Draw(seed, rng.random() < 0.5, rng.random() < 0.3)
    for _ in range(rng.randint(1, 4)):
        kind = rng.choice(["kill", "freeze", "silent", "lose", "sag", "video", "hog", "replan", "land-all", "term"])
        drone = rng.choice(DRONES)
        if kind in ("kill", "freeze"):
            run.inject.append(f"{kind}-agent:{drone}:{rng.choice(['planning', 'flying'])}")
        elif kind == "silent":
            run.inject.append(f"drone-silent:{drone}:{rng.uniform(10, 120):.0f}")
        elif kind == "lose":
            run.inject.append(f"lose-reply:{drone}:{rng.randint(3, 40)}")
        elif kind == "sag":
            run.inject.append(f"battery-sag:{drone}:{rng.uniform(1.5, 4):.1f}")
        elif kind == "video":
            run.inject.append(f"video-loss:{drone}:{rng.uniform(5, 60):.0f}")
        else:
            what = {"hog": "hog", "replan": "replan", "land-all": "land-all", "term": "sigterm"}[kind]
            run.timed.append((round(rng.uniform(4, 25), 1), what))
    return run


@dataclass
class Outcome:
    seed: int
    at_once: bool
    greedy: bool
    faults: list[str]
    code: int | None
    final_inefficiency: float | None
    wall_s: float
    broken: list[str]
    three_hosts: bool = False


def _mission(folder: Path, at_once: bool) -> Path:
    path = folder / "paper.toml"
    path.write_text(PAPER.read_text() + ("\n[execution]\nmax_airborne = 10\n" if at_once else ""))
    return path


def _timed(proc: subprocess.Popen, began: float, run: Draw, endpoint: list[str], stop: threading.Event) -> None:
    """The faults that come from outside the launch, each at its moment."""
    hogs = []
    try:
        for at, what in sorted(run.timed):
            if stop.wait(max(0.0, began + at - time.monotonic())) or proc.poll() is not None:
                return
            if what == "hog":
                hogs.append(subprocess.Popen([sys.executable, "-c", HOG]))
            elif what == "sigterm":
                proc.terminate()
            elif endpoint:
                subprocess.run([*CLI, what, "paper", "--connect", endpoint[0]], capture_output=True, timeout=30)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def fly(run: Draw, out: Path, speed: float) -> tuple[int | None, float, str, bool]:
    """One launch with its faults: (exit code, wall seconds, stderr, whether SIGTERM was sent)."""
    mission = _mission(out.parent, run.at_once)
    command = [*CLI, "launch", str(mission), "--speed", f"{speed:g}", "--out", str(out)]
    if run.greedy:
        command += ["--beta", "1"]
    for spec in run.inject:
        command += ["--inject", spec]
    began = time.monotonic()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    endpoint: list[str] = []
    stop = threading.Event()
    outside = threading.Thread(target=_timed, args=(proc, began, run, endpoint, stop), daemon=True)
    outside.start()
    assert proc.stdout is not None
    for _ in range(400):  # bounded: the endpoint line comes among the first few
        line = proc.stdout.readline()
        if not line:
            break
        if "--connect" in line:
            endpoint.append(line.rsplit("--connect", 1)[1].split()[0])
            break
    try:
        _, stderr = proc.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, stderr = proc.communicate()
    stop.set()
    outside.join(60)
    termed = any(w == "sigterm" and a < time.monotonic() - began for a, w in run.timed)
    return proc.returncode, time.monotonic() - began, stderr, termed


def fly_and_judge(seed: int, work: Path, speed: float) -> Outcome:
    """One launch of the paper's mission with the faults drawn from ``seed``, judged."""
    run = draw(seed)
    code, wall, stderr, termed = fly(run, work, speed)
    time.sleep(0.5)  # (the last children exit)
    broken = judge(run, work, code, stderr, termed)
    results = _json(work / "results.json") or {}
    faults = run.inject + [f"{w}@{a:g}s" for a, w in run.timed]
    return Outcome(run.seed, run.at_once, run.greedy, faults, code, results.get("final_inefficiency"),
                   round(wall, 1), broken)  # fmt: skip


# ------------------------------------------------------------------------------------ invariants
def judge(run: Draw, out: Path, code: int | None, stderr: str, termed: bool) -> list[str]:
    broken: list[str] = []
    # A killed agent, and a frozen one (SIGSTOP: it never runs again, and is killed at the end),
    # leave their records where they stopped: no outcome, and a recorder may lack their end.
    killed = {int(s.split(":")[1]) for s in run.inject if s.startswith(("kill-agent", "freeze-agent"))}
    emulator = _json(out / "emulator.json")
    if emulator is None:
        broken.append("no emulator.json")
    else:
        airspace = emulator.get("airspace") or {}
        if airspace.get("conflicts"):
            broken.append(f"airspace conflicts: {airspace['conflicts'][:2]}")
        up = [d["drone"] for host, d in emulator.items() if host != "airspace" and d.get("flying")]
        if up:
            broken.append(f"drones still in the air at the end: {up}")
    last: dict[int, dict] = {}
    """Each agent's last record, where its records parse."""
    for records in sorted(out.glob("agents/agent-*/records.jsonl")):
        drone = int(records.parent.name.split("-")[1])
        lines = records.read_text(encoding="utf-8", errors="replace").splitlines()
        try:
            rows = [json.loads(line) for line in lines]
        except json.JSONDecodeError:
            broken.append(f"agent {drone}: a records line does not parse")
            continue
        low = [r for r in rows if r.get("kind") == "sensed" and isinstance(r.get("battery"), int)
               and r["battery"] < RESERVE - 1]  # fmt: skip
        if low:
            broken.append(f"drone {drone} sensed at {low[0]['battery']} % (reserve {RESERVE} %)")
        last[drone] = rows[-1] if rows else {}
        if drone not in killed and (not rows or rows[-1].get("event") != "outcome"):
            broken.append(f"agent {drone}: records end with {rows[-1].get('event') if rows else 'nothing'}, no outcome")
    broken += _outcomes_as_exits(out, last)
    completed = code in (0, 4)
    results = _json(out / "results.json")
    if completed and (results is None or not (out / "report" / "index.html").is_file()):
        broken.append("results.json or the report missing after a completed launch")
    expected = {143} if termed else ({4} if results and results.get("failed_drones") else {0})
    if code not in expected and not (termed and code in (0, 4)):  # (a SIGTERM after the end changes nothing)
        broken.append(f"exit {code}, expected {sorted(expected)}")
    if completed and (out / "recording.mcap").is_file():
        broken += _rebuilt(out, killed)
    broken += _tracebacks(out)
    if "Traceback" in stderr:
        broken.append("launch's stderr: a traceback")
    left = _processes_of(out)
    if left:
        broken.append(f"processes left: {left[:3]}")
    return broken


def _outcomes_as_exits(out: Path, last: dict[int, dict]) -> list[str]:
    """Each agent's ``outcome`` record (``last``: its last record) gives the code its process exited
    with (the launcher's ``logs/exits.json``): a campaign found outcomes of 0 from agents that exited 143."""
    broken = []
    for process in _json(out / "logs" / "exits.json") or []:
        if process["injected"] or process["exit"] is None or process["exit"] < 0:
            continue  # killed or frozen on purpose, or killed at the end: no outcome to hold to
        for drone in process["drones"]:
            record = last.get(drone, {})
            if record.get("event") == "outcome" and record.get("code") != process["exit"]:
                broken.append(f"agent {drone}: outcome {record.get('code')}, exit {process['exit']}")
    return broken


def _tracebacks(out: Path) -> list[str]:
    """One line per log of the run that holds a traceback or an exception never retrieved."""
    broken = []
    for log in sorted(out.glob("logs/*.log")):
        text = log.read_text(encoding="utf-8", errors="replace")
        if "Traceback" in text or "never retrieved" in text:
            broken.append(f"{log.name}: a traceback")
    return broken


def _rebuilt(out: Path, killed: set[int]) -> list[str]:
    with tempfile.TemporaryDirectory() as cloud:
        done = subprocess.run(
            [*CLI, "report", cloud, "--recording", str(out / "recording.mcap"), "--mission", str(out / "mission.toml")],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        if done.returncode != 0:
            return [f"report --recording: exit {done.returncode}: {done.stderr.strip()[-200:]}"]
        differ = [
            p.parent.name for p in sorted(out.glob("agents/agent-*/records.jsonl"))
            if int(p.parent.name.split("-")[1]) not in killed and _bytes(Path(cloud) / "agents" / p.parent.name
                                                                          / "records.jsonl") != p.read_bytes()
        ] if (Path(cloud) / "agents").is_dir() else ["all"]  # fmt: skip
    return [f"report --recording: other records for {differ[:3]}"] if differ else []


def _bytes(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None


def _processes_of(out: Path) -> list[int]:
    mark = str(out.resolve()).encode()
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if mark in (entry / "cmdline").read_bytes():
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


def _json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


# ------------------------------------------------------------------------------ three hosts
def draw_cut(seed: int) -> tuple[float, float]:
    """(how long the link is cut, seconds from the last takeoff to the cut), from ``seed``."""
    rng = random.Random(seed)
    return round(rng.uniform(2, 15), 1), round(rng.uniform(0, 6), 1)


def _namespaces() -> set[str]:
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
    return {line.split()[0] for line in listed.splitlines() if line.strip()}


def fly_netns(seed: int, work: Path) -> Outcome:
    """One run of the three-host demo with a drawn cut, judged."""
    cut_s, after = draw_cut(seed)
    before = _namespaces()
    env = {**os.environ, "PYTHON": sys.executable, "CUT_S": f"{cut_s:g}", "CUT_AFTER": f"{after:g}"}
    began = time.monotonic()
    try:
        done = subprocess.run(["bash", str(NETNS_DEMO), str(work)], capture_output=True, text=True, timeout=900,
                              env=env)  # fmt: skip
        code, said = done.returncode, done.stdout + done.stderr
    except subprocess.TimeoutExpired as exc:
        code, said = None, str(exc.stdout or "")
    wall = time.monotonic() - began
    time.sleep(0.5)
    broken = [line.strip() for line in said.splitlines() if "FAIL" in line][:4]
    if code != 0:
        broken.append(f"exit {code}, expected 0")
    broken += _tracebacks(work)
    left = _namespaces() - before
    if left:
        broken.append(f"namespaces left: {sorted(left)}")
    running = _processes_of(work)
    if running:
        broken.append(f"processes left: {running[:3]}")
    cloud = _json(work / "cloud" / "results.json") or {}  # (the cloud's results, from its recording)
    return Outcome(seed, True, False, [f"cut site A<->cloud {cut_s:g} s, {after:g} s after the last takeoff"], code,
                   cloud.get("final_inefficiency"), round(wall, 1), broken, three_hosts=True)  # fmt: skip


def _flight(o: Outcome) -> str:
    if o.three_hosts:
        return "three hosts"
    return ("ten at once" if o.at_once else "one at a time") + (", greedy" if o.greedy else "")


def _percent(share: float | None) -> str:
    return "-" if share is None else f"{100 * share:.1f} %"


def markdown(outcomes: list[Outcome], seed: int) -> str:
    """The runs as a Markdown table, every fault in full."""
    broken = sum(1 for o in outcomes if o.broken)
    head = "| seed | flight | faults | exit | final ineff. | wall s | broken |"
    lines = [f"{len(outcomes)} runs from seed {seed}, {broken} broke an invariant.", "", head, "|---" * 7 + "|"]
    for o in outcomes:
        ineff = _percent(o.final_inefficiency)
        faults = "<br>".join(f"`{f}`" for f in o.faults)
        lines.append(f"| {o.seed} | {_flight(o)} | {faults} | {o.code} | {ineff} | {o.wall_s:.0f} | "
                     f"{'; '.join(o.broken) or '-'} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1, help="run k draws from seed * 1000 + k")
    parser.add_argument("--speed", type=float, default=50.0)
    parser.add_argument("--netns", type=int, default=0, help="and this many three-host runs with a cut link (root)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path, help="also write the table of runs here (the docs' campaign table)")
    parser.add_argument("--keep", type=Path, help="keep every run's folder here (broken runs are kept anyway)")
    args = parser.parse_args()
    console = Console()
    keep = args.keep or Path(tempfile.mkdtemp(prefix="swarmsense-chaos-"))
    outcomes: list[Outcome] = []
    seeds = [args.seed * 1000 + k for k in range(args.runs)]
    jobs: list[tuple[str, Callable[[Path], Outcome]]] = [
        (f"run-{seed}", functools.partial(fly_and_judge, seed, speed=args.speed)) for seed in seeds
    ] + [(f"netns-{args.seed * 1000 + 500 + k}", functools.partial(fly_netns, args.seed * 1000 + 500 + k))
         for k in range(args.netns)]  # fmt: skip
    for name, runner in track(jobs, description="chaos", console=console):
        folder = keep / name
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        outcome = runner(folder / "run")
        outcomes.append(outcome)
        if outcome.broken:
            console.print(f"[red]seed {outcome.seed}[/red] ({folder}): " + "; ".join(outcome.broken), markup=True)
        elif args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
        _write(outcomes, args)  # (after every run: a campaign cut short keeps the runs it made)
    table = Table(title=f"chaos: {len(outcomes)} runs from seed {args.seed}")
    for column in ("seed", "flight", "faults", "exit", "final ineff.", "wall s", "broken"):
        table.add_column(column)
    for o in outcomes:
        ineff = _percent(o.final_inefficiency)
        table.add_row(str(o.seed), _flight(o), "\n".join(o.faults), str(o.code), ineff, f"{o.wall_s:.0f}",
                      "\n".join(o.broken) or "-")  # fmt: skip
    console.print(table)
    broken = sum(1 for o in outcomes if o.broken)
    console.print(f"{broken} of {len(outcomes)} runs broke an invariant; runs kept in {keep}")
    return 1 if broken else 0


def _write(outcomes: list[Outcome], args: argparse.Namespace) -> None:
    """The runs so far into ``--json`` and ``--markdown``."""
    if args.json:
        args.json.write_text(json.dumps([asdict(o) for o in outcomes], indent=1) + "\n")
    if args.markdown:
        args.markdown.write_text(markdown(outcomes, args.seed))


if __name__ == "__main__":
    raise SystemExit(main())
