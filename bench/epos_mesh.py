"""EPOS over Zenoh on loopback: (a) the paper's 10 agents in 10 processes, (b) 1,000 agents in 4.

(a) runs ``swarmsense launch examples/paper.toml --plan-only`` (one agent process per drone,
    40 iterations) and reports the EPOS phase per iteration as the launcher measures it
    (complete membership -> every agent done), and as the agents measure it (joined -> done).
(b) starts ``--processes`` worker processes that each host a contiguous share of 1,000 agents
    (16 Gaussian plans x 100 dims, VAR, 40 iterations; the in-process benchmark's problem),
    meeting through a hub session of this script. It reports the EPOS phase (first process
    joined -> last agent done), messages and bytes per iteration, and checks that the
    selections equal the in-memory bus's bit for bit.
(c) kills (SIGKILL) or freezes (SIGSTOP) one of 6 agent processes mid-round and reports how
    long the others take to notice and exit.

    python bench/epos_mesh.py [--part a|b|c|both] [--repeat 3] [--agents 1000] [--processes 4]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from swarmsense.agents.mesh_bus import MeshBus, RoundConfig  # noqa: E402
from swarmsense.agents.params import EposParams  # noqa: E402
from swarmsense.agents.run import build_hosted_agents, run_epos  # noqa: E402
from swarmsense.transport.bridge import Mesh  # noqa: E402
from swarmsense.transport.config import MeshConfig  # noqa: E402
from swarmsense.transport.keys import KeySpace  # noqa: E402

LOOPBACK = "tcp/127.0.0.1:0"
LAUNCH = [sys.executable, "-m", "swarmsense", "launch", str(ROOT / "examples" / "paper.toml"), "--plan-only"]


# ---------------------------------------------------------------------------------------- (a)
def part_a(repeat: int, extra: list[str]) -> None:
    per_iteration, agent_side = [], []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            subprocess.run(
                [*LAUNCH, "--out", str(out), *extra],
                check=True,
                capture_output=True,
                timeout=300,
                cwd=ROOT,
            )
            document = json.loads((out / "results.json").read_text())
            iterations = document["epos"]["iterations"]
            per_iteration.append(document["epos"]["seconds"] / iterations * 1000)
            agents = []
            for folder in sorted((out / "agents").iterdir()):
                for line in (folder / "records.jsonl").read_text().splitlines():
                    record = json.loads(line)
                    if record["event"] == "done":
                        agents.append(record["epos_seconds"] / iterations * 1000)
            agent_side.append(max(agents))
            mesh = document["epos"]["mesh"]
    print(
        f"(a) 10 agents in 10 processes{' ' + ' '.join(extra) if extra else ''}, 40 iterations: "
        f"{statistics.median(per_iteration):.2f} ms per iteration median of {repeat} "
        f"(runs: {', '.join(f'{v:.2f}' for v in per_iteration)}; agents' own clocks: "
        f"{statistics.median(agent_side):.2f} ms); {mesh['messages_per_iteration']:.0f} messages and "
        f"{mesh['bytes_per_iteration'] / 1000:.1f} kB per iteration"
    )


# ---------------------------------------------------------------------------------------- (c)
def part_c(repeat: int) -> None:
    """Failure detection: time from SIGKILL/SIGSTOP of one agent process until every other exited."""
    sys.path.insert(0, str(ROOT / "tests"))
    from meshkit import write_mission

    for sig, victim in ((signal.SIGKILL, 5), (signal.SIGSTOP, 2)):
        times = [asyncio.run(_detect_once(write_mission, sig, victim)) for _ in range(repeat)]
        print(
            f"(c) {sig.name} of agent {victim} of 6 mid-round: the 5 others exited after "
            f"{statistics.median(times):.2f} s median of {repeat} (runs: {', '.join(f'{t:.2f}' for t in times)})"
        )


async def _detect_once(write_mission, sig: signal.Signals, victim: int) -> float:
    hub = await Mesh.open(MeshConfig(listen=(LOOPBACK,), admin_space=True))
    procs: dict[int, subprocess.Popen] = {}
    try:
        endpoints = await hub.locators()
        with tempfile.TemporaryDirectory() as tmp:
            mission = write_mission(Path(tmp), drones=6, iterations=100_000)
            out = Path(tmp) / "agents"
            for drone in range(1, 7):
                command = [sys.executable, "-m", "swarmsense", "agent", str(mission), "--drone", str(drone)]
                command += ["--out", str(out), "--listen", LOOPBACK, "--connect", endpoints[0]]
                procs[drone] = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            records = out / f"agent-{victim}" / "records.jsonl"
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                if records.is_file() and records.read_text().count('"iteration"') > 50:
                    break
                await asyncio.sleep(0.05)
            os.kill(procs[victim].pid, sig)
            started = time.monotonic()
            for drone, proc in procs.items():
                if drone != victim:
                    proc.wait(60)
            return time.monotonic() - started
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.wait(10)
        await hub.close()


# ---------------------------------------------------------------------------------------- (b)
def problem(agents: int, plans: int, dims: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(2026)
    return [rng.normal(size=(plans, dims)) for _ in range(agents)], [np.zeros(plans) for _ in range(agents)]


def bench_params(iterations: int) -> EposParams:
    return EposParams(num_iterations=iterations, num_children=2, global_cost="VAR", local_cost="INDEX")


async def worker(args: argparse.Namespace) -> None:
    sets, scores = problem(args.agents, args.plans, args.dims)
    members = list(range(args.agents))
    if args.assign == "interleaved":
        hosted_ids = members[args.first :: args.processes]
    else:
        hosted_ids = members[args.first * args.count : (args.first + 1) * args.count]
    hosted = {m: (sets[m], scores[m]) for m in hosted_ids}
    agents, _ = build_hosted_agents(members, hosted, bench_params(args.iterations))
    mesh = await Mesh.open(MeshConfig(listen=(LOOPBACK,), connect=tuple(args.connect)))
    try:
        bus = MeshBus(mesh, KeySpace("bench"), agents, members, RoundConfig(join_timeout=120, step_timeout=30))
        report = await bus.run()
    finally:
        await mesh.close()
    result = {
        "joined": report.joined_s,
        "finished": report.finished_s,
        "sent": report.sent,
        "sent_bytes": report.sent_bytes,
        "busy": report.busy_s,
        "dropped": dict(report.dropped),
        "selections": {a.agent: [r.selected for r in a.history] for a in agents},
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    Path(args.result).write_text(json.dumps(result))


async def part_b_once(args: argparse.Namespace, expected: np.ndarray, tmp: Path) -> dict:
    hub = await Mesh.open(MeshConfig(listen=(LOOPBACK,), admin_space=True))
    try:
        endpoints = await hub.locators()
        share = -(-args.agents // args.processes)
        procs = []
        for k in range(args.processes):
            profile = ["-m", "cProfile", "-o", f"/tmp/prof-w{k}"] if os.environ.get("BENCH_PROFILE") else []
            command = [sys.executable, *profile, __file__, "--worker", "--first", str(k), "--count", str(share)]
            command += ["--processes", str(args.processes), "--assign", args.assign]
            command += ["--agents", str(args.agents), "--plans", str(args.plans), "--dims", str(args.dims)]
            command += ["--iterations", str(args.iterations), "--result", str(tmp / f"w{k}.json")]
            for endpoint in endpoints:
                command += ["--connect", endpoint]
            procs.append(await asyncio.create_subprocess_exec(*command))
        codes = [await asyncio.wait_for(p.wait(), 600) for p in procs]
    finally:
        await hub.close()
    if any(codes):
        raise SystemExit(f"a worker failed: exit codes {codes}")
    results = [json.loads((tmp / f"w{k}.json").read_text()) for k in range(args.processes)]
    got = np.zeros_like(expected)
    for result in results:
        for agent, selected in result["selections"].items():
            got[:, int(agent)] = selected
    return {
        "seconds": max(r["finished"] for r in results) - min(r["joined"] for r in results),
        "sent": sum(r["sent"] for r in results),
        "bytes": sum(r["sent_bytes"] for r in results),
        "busy": [r["busy"] for r in results],
        "dropped": sum(sum(r["dropped"].values()) for r in results),
        "exact": bool(np.array_equal(got, expected)),
        "peak_mb": max(r["peak_mb"] for r in results),
    }


def part_b(args: argparse.Namespace) -> None:
    sets, scores = problem(args.agents, args.plans, args.dims)
    started = time.perf_counter()
    reference = run_epos(sets, scores, bench_params(args.iterations))
    memory_s = time.perf_counter() - started
    runs = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(asyncio.run(part_b_once(args, reference.selections, Path(tmp))))
    best = min(runs, key=lambda r: r["seconds"])
    it = args.iterations
    print(
        f"(b) {args.agents} agents in {args.processes} processes, {args.plans} plans x {args.dims} dims, {it} "
        f"iterations: EPOS phase {statistics.median(r['seconds'] for r in runs):.2f} s median of {args.repeat} "
        f"(best {best['seconds']:.2f} s; in-memory bus {memory_s:.2f} s); {best['sent'] / it:.0f} messages and "
        f"{best['bytes'] / it / 1e6:.2f} MB per iteration; busy per process "
        f"{', '.join(f'{b:.1f}' for b in best['busy'])} s; peak RSS per process {best['peak_mb']:.0f} MB; "
        f"dropped {best['dropped']}; selections equal to the in-memory bus: {all(r['exact'] for r in runs)}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["a", "b", "c", "both"], default="both", help="both = a and b")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--agents", type=int, default=1000)
    parser.add_argument("--processes", type=int, default=4)
    parser.add_argument("--plans", type=int, default=16)
    parser.add_argument("--dims", type=int, default=100)
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument(
        "--assign",
        choices=["contiguous", "interleaved"],
        default="contiguous",
        help="(b) agents per process: consecutive ids (as launch does) or every P-th id",
    )
    parser.add_argument("--router", action="store_true", help="(a) also through a router, agents as clients")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--first", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--connect", action="append", default=[], help=argparse.SUPPRESS)
    parser.add_argument("--result", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        asyncio.run(worker(args))
        return
    if args.part in ("a", "both"):
        part_a(args.repeat, [])
        if args.router:
            router = subprocess.Popen(
                [sys.executable, "-m", "swarmsense", "router", "--listen", "tcp/127.0.0.1:0"],
                stdout=subprocess.PIPE,
                text=True,
                cwd=ROOT,
            )
            try:
                endpoint = router.stdout.readline().split("listening on", 1)[1].split()[0]
                part_a(args.repeat, ["--mode", "client", "--connect", endpoint])
            finally:
                router.terminate()
                router.wait(10)
    if args.part in ("b", "both"):
        part_b(args)
    if args.part == "c":
        part_c(args.repeat)


if __name__ == "__main__":
    main()
