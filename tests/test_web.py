"""The live view in a browser (``mission/live/web.py``) and recordings in MCAP, on their own.

The web view is a real aiohttp server on loopback, read by a real HTTP client; the dashboard it
serves is fed the envelopes agents put on the mesh. The MCAP files are read back with the
``mcap`` package's own reader.
"""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time

import aiohttp
import pytest
from mcap.reader import make_reader
from worlds import LOOPBACK

from swarmsense.mission.live.dashboard import Dashboard
from swarmsense.mission.live.mcap_recording import McapRecorder, read_recording
from swarmsense.mission.live.watch import recording_messages
from swarmsense.mission.live.web import QUEUE, WebError, WebView, parse_address
from swarmsense.transport.envelope import pack

MAP = {"rows": 2, "cols": 2, "required": [10.0, 10.0, 0.0, 10.0], "width_cm": 84.0, "height_cm": 59.0,
       "reserve_percent": 15.0}  # fmt: skip
JPEG = b"\xff\xd8\xff\xe0" + b"x" * 2000 + b"\xff\xd9"


def _telemetry(drone: int, battery: int, x: float, state: str = "flying") -> tuple[str, bytes]:
    body = {"state": state, "battery": battery, "cell": 1, "sensed_s": {"1": 4.0}, "plan_s": 20.0,
            "energy_planned_j": 800.0, "energy_measured_j": 650.0, "map": MAP, "position_cm": [x, 14.75],
            "heading_deg": 0.0, "pad_cm": [-15.0, -15.0], "route": [1, 3], "time_factor": [50.0, 40.0 + drone],
            "epos": {"run": 1, "iteration": battery % 5, "iterations": 5,
                     "global_cost": 1.0 / (1 + battery % 5)}}  # fmt: skip
    return f"swarmsense/paper/drone/{drone}/telemetry", pack("paper", 1, 0, drone, body)


def _frame(drone: int, cell: int) -> tuple[str, bytes]:
    body = {"cell": cell, "jpeg": JPEG, "width": 320, "height": 240, "time_s": 12.5, "png_bytes": 9000}
    return f"swarmsense/paper/drone/{drone}/frame", pack("paper", 1, 0, drone, body)


async def _served(dashboard: Dashboard) -> WebView:
    site = WebView(dashboard, LOOPBACK, 0)
    await site.start()
    return site


async def test_state_json_lists_every_drone_with_battery_state_and_position_and_counts_bad_samples():
    dashboard = Dashboard("paper")
    for drone in (1, 2, 3):
        dashboard.feed(*_telemetry(drone, 80 + drone, 21.0 * drone))
    dashboard.feed("swarmsense/paper/drone/2/telemetry", b"\x00not an envelope")
    dashboard.feed("swarmsense/paper/drone/2/telemetry", pack("paper", 1, 0, 2, {"position_cm": "nowhere"}))
    site = await _served(dashboard)
    try:
        async with aiohttp.ClientSession() as http:
            async with http.get(site.url + "state.json") as response:
                state = await response.json()
            async with http.get(site.url) as response:
                page = await response.text()
            async with http.get(site.url + "frame/1.jpg") as response:
                assert response.status == 404  # no picture yet
    finally:
        await site.stop()
    assert state["mission"] == "paper" and [d["id"] for d in state["drones"]] == [1, 2, 3]
    for d in state["drones"]:
        assert d["battery"] == 80 + d["id"] and d["state"] == "flying" and d["position_cm"] == [21.0 * d["id"], 14.75]
        assert d["planned_s"] == 20.0 and d["sensed_s"] == 4.0 and d["age_s"] is not None
    assert state["map"]["rows"] == 2 and state["map"]["required"] == MAP["required"]
    assert state["ignored"] == 2  # counted, never rendered
    assert state["time_factor"] == [50.0, 43.0]  # the newest sample's: asked, achieved
    assert "time x43 of x50" in dashboard.render().renderables[0].plain
    assert "<svg" in page and "EventSource" in page and "http" not in page.split("<script>")[0].split("</title>")[1]


@pytest.mark.slow  # (real timers: a stalled client's timeout)
async def test_events_stream_the_view_and_pictures_and_a_client_that_never_reads_is_dropped():
    dashboard = Dashboard("paper")
    dashboard.feed(*_telemetry(1, 90, 21.0))
    site = await _served(dashboard)
    # A browser that opens the stream and never reads: its socket buffers fill, then its queue.
    host, port = LOOPBACK, site.port
    stuck = socket.create_connection((host, port))
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stuck.sendall(f"GET /events HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
    messages: list[dict] = []

    async def read(response) -> None:  # a browser that keeps up
        async for line in response.content:
            if line.startswith(b"data: "):
                messages.append(json.loads(line[6:]))

    try:
        async with aiohttp.ClientSession() as http, http.get(site.url + "events") as response:
            assert response.headers["Content-Type"].startswith("text/event-stream")
            reader = asyncio.create_task(read(response))
            fed = 0
            deadline = time.monotonic() + 20
            while (site.dropped == 0 or len(messages) < 6) and time.monotonic() < deadline:
                for _ in range(10):  # the mesh side: samples and pictures, as fast as they come
                    dashboard.feed(*_telemetry(1, 90 - fed % 40, 21.0 + fed % 7))
                    key, value = _frame(1, fed % 4)
                    dashboard.feed(key, value)
                    site.notify(key, value)
                    fed += 1
                await asyncio.sleep(0.005)
            reader.cancel()
    finally:
        stuck.close()
        await site.stop()
    assert site.dropped == 1  # the one that never read, not the one that did
    kinds = {m["type"] for m in messages}
    assert kinds == {"state", "frame"}, kinds
    states = [m["state"] for m in messages if m["type"] == "state"]
    assert states[0]["drones"][0]["id"] == 1
    assert any(m["type"] == "frame" and m["drone"] == 1 for m in messages)


async def test_a_hundred_clients_all_get_the_view_and_the_feed_never_waits_for_them():
    dashboard = Dashboard("paper")
    dashboard.feed(*_telemetry(1, 90, 21.0))
    site = await _served(dashboard)
    try:
        async with aiohttp.ClientSession(connector=aiohttp.TCPConnector(limit=0)) as http:
            responses = await asyncio.gather(*(http.get(site.url + "events") for _ in range(100)))
            firsts = await asyncio.gather(*(r.content.readline() for r in responses))
            assert len(site.clients) == 100
            # Each client's queue is bounded: the feed puts and moves on, whatever the clients do.
            for _ in range(QUEUE * 3):
                key, value = _frame(1, 2)
                dashboard.feed(key, value)
                site.notify(key, value)
            assert all(len(c.queue._queue) <= QUEUE for c in site.clients)
            for r in responses:
                r.close()
    finally:
        await site.stop()
    assert all(line.startswith(b"retry: 1000") for line in firsts)
    assert site.dropped == 100  # none read the burst: all dropped, none waited for


async def test_a_web_port_in_use_is_a_one_line_error():
    holder = socket.socket()
    holder.bind((LOOPBACK, 0))
    holder.listen()
    port = holder.getsockname()[1]
    try:
        site = WebView(Dashboard("paper"), LOOPBACK, port)
        with pytest.raises(WebError) as caught:
            await site.start()
    finally:
        holder.close()
    assert "\n" not in str(caught.value) and f"{LOOPBACK}:{port}" in str(caught.value)
    assert parse_address("8080") == (LOOPBACK, 8080) and parse_address("0.0.0.0:81") == ("0.0.0.0", 81)
    with pytest.raises(WebError):
        parse_address("localhost:eighty")


def test_an_mcap_recording_reads_back_a_channel_per_key_every_message_and_pictures_for_foxglove(tmp_path):
    path = tmp_path / "recording.mcap"
    recorder = McapRecorder(path, "paper")
    sent: dict[str, int] = {}
    for i in range(30):
        for drone in (1, 2):
            key, value = _telemetry(drone, 90 - i, 10.0 + i)
            recorder.add(key, value)
            sent[key] = sent.get(key, 0) + 1
    recorder.add(*_frame(2, 3))
    recorder.add("swarmsense/paper/drone/1/event", pack("paper", 1, 0, 1, {"kind": "takeoff", "battery": 90}))
    recorder.add("swarmsense/paper/control", pack("paper", 1, 0, 0, {"command": "replan"}))
    recorder.add("swarmsense/paper/alive/2", False)
    recorder.add("swarmsense/paper/drone/1/telemetry", b"\x00garbage")
    recorder.close()
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert {k: counts[k] for k in sent} == sent  # a channel per telemetry key, every message
    assert counts["swarmsense/paper/drone/2/frame"] == 1 and counts["swarmsense/paper/membership"] == 1
    assert counts["swarmsense/paper/unreadable"] == 1 and counts["swarmsense/paper/control"] == 1
    schemas = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id] for c in summary.channels}
    image = schemas["swarmsense/paper/drone/2/frame"]
    assert image.name == "foxglove.CompressedImage" and image.encoding == "jsonschema"
    assert set(json.loads(image.data)["properties"]) == {"timestamp", "frame_id", "data", "format"}
    assert all(summary.channels[c].message_encoding == "json" for c in summary.channels)
    messages = list(read_recording(path))
    frame = next(m for m in messages if m[1] == "foxglove.CompressedImage")[4]
    assert frame["format"] == "jpeg" and frame["frame_id"] == "drone-2"
    assert all(m[2] > 1e18 and m[3] > 1e18 for m in messages)  # log and publish times in ns
    # And it plays back as what was put on the mesh: the picture whole again.
    again = recording_messages(path)
    frames = [payload for _, key, payload in again if key.endswith("/frame")]
    assert len(frames) == 1 and JPEG in frames[0]
    assert sum(key.endswith("/telemetry") for _, key, _ in again) == 60  # (the garbage stays out)


WRITER = """
import sys, time
from pathlib import Path
from swarmsense.mission.live.mcap_recording import McapRecorder
from swarmsense.transport.envelope import pack
recorder = McapRecorder(Path(sys.argv[1]), "paper")
n = 0
while True:
    recorder.add("swarmsense/paper/drone/1/telemetry", pack("paper", 1, 0, 1, {"n": n, "t": time.time()}))
    n += 1
    time.sleep(0.01)
"""


@pytest.mark.slow
def test_a_hard_kill_loses_at_most_the_last_second_of_an_mcap_recording(tmp_path):
    path = tmp_path / "killed.mcap"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(path)])
    try:
        time.sleep(3.5)
    finally:
        writer.send_signal(signal.SIGKILL)
        killed_at = time.time()
        writer.wait(10)
    bodies = [m[4]["body"] for m in read_recording(path)]
    assert len(bodies) > 100
    assert [b["n"] for b in bodies] == list(range(len(bodies)))  # in order, none lost before the end
    assert killed_at - bodies[-1]["t"] <= 1.0 + 0.2  # at most the last second (and a scheduling hiccup)


def test_the_page_is_one_self_contained_file():
    from swarmsense.mission.live.web import page

    html = page().decode()
    assert "<script src" not in html and "<link" not in html and "//cdn" not in html
    assert len(html) < 20_000


async def test_beyond_loopback_the_view_serves_only_with_its_token():
    dashboard = Dashboard("paper")
    dashboard.feed(*_telemetry(1, 90, 21.0))
    dashboard.feed(*_frame(1, 3))
    site = WebView(dashboard, "0.0.0.0", 0)  # (reached below through 127.0.0.1 only)
    await site.start()
    try:
        assert site.token and site.url.endswith(f"/?token={site.token}")
        base = f"http://{LOOPBACK}:{site.port}"
        async with aiohttp.ClientSession() as http:
            for path in ("/", "/state.json", "/events", "/frame/1.jpg"):
                for query in ("", "?token=wrong", f"?token={site.token[:-1]}"):
                    async with http.get(base + path + query) as response:
                        assert response.status == 401, (path, query)
            async with http.get(f"{base}/?token={site.token}") as response:
                assert response.status == 200 and "EventSource" in await response.text()
            async with http.get(f"{base}/state.json?token={site.token}") as response:
                assert response.status == 200 and (await response.json())["drones"][0]["id"] == 1
            async with http.get(f"{base}/frame/1.jpg?n=1&token={site.token}") as response:
                assert response.status == 200 and (await response.read()) == JPEG
        assert site.refused == 12
    finally:
        await site.stop()
    assert WebView(dashboard, LOOPBACK, 0).token is None  # on loopback: as before, no token


async def test_with_a_deploy_profiles_certificate_the_view_serves_https_only(tmp_path):
    import ssl

    from swarmsense.mission.live.web import web_address
    from swarmsense.transport.keys import KeySpace
    from swarmsense.transport.security import Reach, write_profile

    profile = write_profile(tmp_path / "profile", KeySpace("paper"), [1], Reach([LOOPBACK], [], []))
    address = web_address("0.0.0.0:0", str(profile.folder / "router.pem"))  # its key: router-key.pem
    dashboard = Dashboard("paper")
    dashboard.feed(*_telemetry(1, 90, 21.0))
    site = WebView.at(dashboard, address)
    await site.start()
    try:
        assert site.url.startswith("https://") and site.token
        trusting = ssl.create_default_context(cafile=str(profile.ca))
        async with aiohttp.ClientSession() as http:
            base = f"https://{LOOPBACK}:{site.port}"
            async with http.get(f"{base}/state.json?token={site.token}", ssl=trusting) as response:
                assert response.status == 200 and (await response.json())["drones"][0]["id"] == 1
            async with http.get(f"{base}/", ssl=trusting) as response:
                assert response.status == 401  # HTTPS does not replace the token
            with pytest.raises(aiohttp.ClientError):  # plain HTTP: the server speaks TLS only
                async with http.get(f"http://{LOOPBACK}:{site.port}/?token={site.token}") as response:
                    await response.read()
            with pytest.raises(aiohttp.ClientConnectorCertificateError):  # a client without the CA
                async with http.get(f"{base}/?token={site.token}") as response:
                    await response.read()
    finally:
        await site.stop()


def test_a_missing_or_foreign_certificate_for_the_view_is_one_line_naming_the_flag(tmp_path):
    from swarmsense.mission.live.web import web_address

    with pytest.raises(WebError, match=r"--web-cert: .*nothing\.pem is not a file"):
        web_address("8443", str(tmp_path / "nothing.pem"))
    (tmp_path / "a.pem").write_text("not a certificate")
    (tmp_path / "a-key.pem").write_text("not a key")
    with pytest.raises(WebError, match="not a PEM certificate and its key"):
        web_address("8443", str(tmp_path / "a.pem"))
    with pytest.raises(WebError, match="--web-key needs --web-cert"):
        web_address("8443", None, str(tmp_path / "a-key.pem"))
