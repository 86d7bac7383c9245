"""The browser view and the MCAP recording under a real feed: a flown run of the paper's mission
(10 drones, telemetry at 4 Hz) replayed at its own pace (at most ``--seconds``) into ``watch --web
--record FILE.mcap``, with one browser-like client reading ``/events``. Measures:

* the page's size (``/``) and of one ``/state.json``,
* SSE messages (and bytes) per second the client got,
* the CPU of the ``watch --web --record`` process (share of one core, over the replay),
* MCAP bytes per drone-minute of recording.

Usage: .venv/bin/python bench/web_view.py [--run RUN_DIR] [--seconds 30] [--json FILE]
(without ``--run`` it first flies the paper's mission at x50 into a temporary folder)
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import aiohttp

from swarmsense.transport.bridge import Mesh
from swarmsense.transport.config import MeshConfig

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "swarmsense"]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


async def measure(run: Path, seconds: float, work: Path) -> dict:
    from swarmsense.mission.live.mcap_recording import read_recording
    from swarmsense.mission.live.watch import replay

    router_port, web_port = _free_port(), _free_port()
    endpoint = f"tcp/127.0.0.1:{router_port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    router = subprocess.Popen([*CLI, "router", "--listen", endpoint], **quiet)
    recording = work / "bench.mcap"
    watcher = subprocess.Popen(
        [*CLI, "watch", "paper", "--connect", endpoint, "--snapshot", "--duration", str(seconds + 15),
         "--web", f"127.0.0.1:{web_port}", "--record", str(recording)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    url = f"http://127.0.0.1:{web_port}/"
    got = {"messages": 0, "bytes": 0}
    try:
        async with aiohttp.ClientSession() as http:
            for _ in range(200):
                try:
                    async with http.get(url + "state.json") as response:
                        if response.status == 200:
                            break
                except aiohttp.ClientError:
                    await asyncio.sleep(0.1)
            async with http.get(url) as response:
                page_bytes = len(await response.read())
            config = MeshConfig(mode="client", connect=(endpoint,))
            async with await Mesh.open(config) as mesh, http.get(url + "events") as events:

                async def read() -> None:
                    async for line in events.content:
                        if line.startswith(b"data: "):
                            got["messages"] += 1
                            got["bytes"] += len(line)

                reader = asyncio.create_task(read())
                await asyncio.sleep(1.0)
                cpu0, t0, before = _cpu_s(watcher.pid), time.monotonic(), dict(got)
                # The run at its own pace (its agents' 4 Hz telemetry), at most ``seconds`` of it.
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(replay(run, mesh, "paper", speed=1.0), seconds)
                cpu1, t1 = _cpu_s(watcher.pid), time.monotonic()
                after = dict(got)
                async with http.get(url + "state.json") as response:
                    state_bytes = len(await response.read())
                reader.cancel()
        watcher.wait(seconds + 30)
    finally:
        for proc in (watcher, router):
            if proc.poll() is None:
                proc.terminate()
                proc.wait(10)
    messages = list(read_recording(recording))
    span_s = (messages[-1][2] - messages[0][2]) / 1e9 if len(messages) > 1 else 0.0
    drones = len({m[0].split("/")[3] for m in messages if "/drone/" in m[0]})
    return {
        "page_bytes": page_bytes,
        "state_json_bytes": state_bytes,
        "sse_messages_per_s": (after["messages"] - before["messages"]) / (t1 - t0),
        "sse_bytes_per_s": (after["bytes"] - before["bytes"]) / (t1 - t0),
        "watch_cpu_share": (cpu1 - cpu0) / (t1 - t0),
        "mcap_messages": len(messages),
        "mcap_bytes": recording.stat().st_size,
        "mcap_bytes_per_drone_minute": recording.stat().st_size / max(1, drones) / (span_s / 60.0) if span_s else None,
        "drones": drones,
        "seconds": t1 - t0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, help="a flown run folder (default: fly the paper's mission at x50)")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        run = args.run
        if run is None:
            run = work / "run"
            subprocess.run([*CLI, "launch", str(ROOT / "examples" / "paper.toml"), "--speed", "50", "--out", str(run)],
                           check=True, capture_output=True, timeout=900)  # fmt: skip
        figures = asyncio.run(measure(run, args.seconds, work))
    for name, value in figures.items():
        print(f"{name:32} {value:.3f}" if isinstance(value, float) else f"{name:32} {value}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
