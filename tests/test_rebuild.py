"""An agent's folder over the mesh into a recording, and back out: ``report --recording``.

Real Zenoh sessions on loopback carry the agent's records feed to a recorder; the folder
written back from the MCAP file must be the agent's own, byte for byte, and a lost piece
must show as a hole (and be filled by the agent's last sweep).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from meshkit import open_hub, open_peer

from swarmsense.mission.live.mcap_recording import McapRecorder
from swarmsense.mission.live.rebuild import RebuildError, write_agent_folders
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.records import RecordWriter, agent_dir
from swarmsense.mission.swarm import records_feed
from swarmsense.mission.swarm.records_feed import BATCH_BYTES, RecordsFeed
from swarmsense.transport.bridge import Mesh
from swarmsense.transport.envelope import decode, pack
from swarmsense.transport.folder_receipts import Receipts
from swarmsense.transport.keys import KeySpace

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"


async def _feed_into_recording(tmp_path: Path, lose: set[int], sweep: bool) -> tuple[Path, Path, RecordsFeed]:
    """Agent 3 writes ~150 kB of records (lines longer than the envelope's 1 kB text cap, one
    longer than a whole batch) and a plans file; a recorder takes its batches but those in ``lose``."""
    mission = load_mission(EXAMPLE)
    keys = KeySpace(mission.mission.id)
    agent_side = tmp_path / "site" / "agents"
    folder = agent_dir(agent_side, 3)
    folder.mkdir(parents=True)
    (folder / "plans.json").write_text(json.dumps({"plans": list(range(400))}), encoding="utf-8")
    feed = RecordsFeed(keys, 3, folder)
    writer = RecordWriter(folder / "records.jsonl", tee=feed.line)
    writer.write("planned", run=1, seed=7)  # before the mesh is open: kept for it
    hub, locators = await open_hub()
    agent = await open_peer(locators)
    cloud = await open_peer(locators)
    recording = tmp_path / "cloud" / "recording.mcap"
    recorder = McapRecorder(recording, mission.mission.id)
    inbox = cloud.inbox()
    cloud.subscribe(f"{keys.root}/drone/*/records", inbox)
    try:
        await asyncio.sleep(0.5)  # the subscription reaches the agent's session
        feed.mesh = agent
        for i in range(120):
            writer.write("iteration", run=1, t=i, global_response=[0.1 * i] * 120)  # ~1.5 kB each
            if i % 40 == 39:
                feed.flush()
        writer.write("flight", run=1, visits=[{"cell": c, "note": "x" * 500} for c in range(140)])  # > a batch
        feed.flush()
        if sweep:
            feed.sweep()
        seen = 0
        expected = feed.seq
        for _ in range(200):  # bounded: 10 s
            if seen == expected:
                break
            try:
                key, value = await inbox.get(0.05)
            except TimeoutError:
                continue
            if seen not in lose:
                recorder.add(key, value)
            seen += 1
        assert seen == expected, f"{seen} of {expected} batches arrived"
    finally:
        recorder.close()
        writer.close()
        for mesh in (agent, cloud, hub):
            await mesh.close()
    return recording, folder, feed


async def test_an_agents_folder_comes_back_from_the_recording_byte_for_byte(tmp_path):
    recording, folder, feed = await _feed_into_recording(tmp_path, lose=set(), sweep=False)
    assert feed.seq >= 4  # three flushes, and the flight line alone took more than one batch
    out = tmp_path / "cloud"
    done = write_agent_folders(recording, out, load_mission(EXAMPLE))
    assert done.agents == [3] and not done.missing
    rebuilt = agent_dir(out / "agents", 3)
    assert (rebuilt / "records.jsonl").read_bytes() == (folder / "records.jsonl").read_bytes()
    assert (rebuilt / "plans.json").read_text() == (folder / "plans.json").read_text()
    assert len((folder / "records.jsonl").read_bytes()) > 2 * BATCH_BYTES
    # Records already in the folder are the truth: a second rebuild keeps them.
    (rebuilt / "records.jsonl").write_text('{"event": "local"}\n', encoding="utf-8")
    again = write_agent_folders(recording, out, load_mission(EXAMPLE))
    assert again.kept == [3] and (rebuilt / "records.jsonl").read_text() == '{"event": "local"}\n'


async def test_a_lost_batch_is_a_named_hole_and_the_agents_last_sweep_fills_it(tmp_path):
    recording, folder, _ = await _feed_into_recording(tmp_path / "lost", lose={1}, sweep=False)
    out = tmp_path / "lost" / "cloud"
    done = write_agent_folders(recording, out, load_mission(EXAMPLE))
    original = (folder / "records.jsonl").read_bytes()
    [(start, end)] = done.missing[3]
    assert 0 < start < end < len(original)
    assert any(f"bytes {start}-{end}" in line for line in done.lines())
    rebuilt = (agent_dir(out / "agents", 3) / "records.jsonl").read_bytes()
    assert rebuilt == original[:start] + original[end:]  # the lines around the hole, whole

    recording, folder, _ = await _feed_into_recording(tmp_path / "swept", lose={1}, sweep=True)
    out = tmp_path / "swept" / "cloud"
    done = write_agent_folders(recording, out, load_mission(EXAMPLE))
    assert not done.missing
    rebuilt = (agent_dir(out / "agents", 3) / "records.jsonl").read_bytes()
    assert rebuilt == (folder / "records.jsonl").read_bytes()


def test_a_selection_published_after_the_last_batch_comes_back_as_the_agents_selection_json(tmp_path):
    """An agent frozen right after its round (chaos seed 5069) published its plan, and no batch
    more: the rebuild writes that selection as the agent wrote it, and keeps a newer one the batches held."""
    mission = load_mission(EXAMPLE)
    keys = KeySpace(mission.mission.id)
    recording = tmp_path / "recording.mcap"
    recorder = McapRecorder(recording, mission.mission.id)
    records = b'{"event": "planned", "run": 1}\n'
    for drone in (3, 4):
        recorder.add(
            keys.records(drone), pack(keys.mission, 0, 0, drone, {"seq": 0, "at": 0, "text": records, "files": {}})
        )
    held = {"run": 3, "plan_index": 5}  # drone 4's batches brought a later round's selection
    batch = {"seq": 1, "at": len(records), "text": b"", "files": {"selection.json": json.dumps(held).encode()}}
    recorder.add(keys.records(4), pack(keys.mission, 0, 0, 4, batch))
    for drone, run, index in ((3, 1, 7), (3, 2, 11), (3, 1, 2), (4, 2, 9)):
        selection = {"mission": keys.mission, "run": run, "drone": drone, "plan_index": index}
        recorder.add(f"{keys.root}/drone/{drone}/plan", pack(keys.mission, run, 39, drone, selection))
    recorder.close()
    done = write_agent_folders(recording, tmp_path / "cloud", mission)
    assert done.agents == [3, 4]
    written = json.loads((agent_dir(tmp_path / "cloud" / "agents", 3) / "selection.json").read_text())
    assert (written["run"], written["plan_index"]) == (2, 11)  # the latest round's, not the last message's
    assert json.loads((agent_dir(tmp_path / "cloud" / "agents", 4) / "selection.json").read_text()) == held


def test_a_recording_without_the_missions_records_is_a_clear_error(tmp_path):
    mission = load_mission(EXAMPLE)
    with pytest.raises(RebuildError, match="MCAP"):
        write_agent_folders(tmp_path / "cloud.jsonl", tmp_path, mission)
    recording = tmp_path / "other.mcap"
    McapRecorder(recording, "other").close()
    with pytest.raises(RebuildError, match="no agents' records of mission 'paper'"):
        write_agent_folders(recording, tmp_path, mission)


@dataclass
class _Site:
    """One agent's folder and feed on a site, and the cloud's recording of it (``_site_and_cloud``)."""

    feed: RecordsFeed
    writer: RecordWriter
    folder: Path
    mesh: Mesh
    recording: Path


@contextlib.asynccontextmanager
async def _site_and_cloud(tmp_path: Path, drone: int, takes: Callable[[bytes], bool]) -> AsyncIterator[_Site]:
    """Agent ``drone``'s records feed and a cloud recorder that answers receipts, over real
    sessions; the cloud holds (and answers) only the batches ``takes`` lets through."""
    mission = load_mission(EXAMPLE)
    keys = KeySpace(mission.mission.id)
    folder = agent_dir(tmp_path / "site" / "agents", drone)
    folder.mkdir(parents=True)
    feed = RecordsFeed(keys, drone, folder)
    writer = RecordWriter(folder / "records.jsonl", tee=feed.line)
    hub, locators = await open_hub()
    agent = await open_peer(locators)
    cloud = await open_peer(locators)
    recording = tmp_path / "cloud" / "recording.mcap"
    recorder, receipts = McapRecorder(recording, mission.mission.id), Receipts(keys)
    inbox = cloud.inbox()
    cloud.subscribe(f"{keys.root}/drone/*/records", inbox)

    async def cloud_side() -> None:
        while True:
            key, value = await inbox.get()
            if takes(value):
                recorder.add(key, value)
                receipts.answer(cloud, key, value)

    following = asyncio.create_task(cloud_side())
    try:
        await asyncio.sleep(0.5)  # the subscriptions reach the other sessions
        yield _Site(feed, writer, folder, agent, recording)
    finally:
        following.cancel()
        recorder.close()
        writer.close()
        for mesh in (agent, cloud, hub):
            await mesh.close()


async def test_a_recorder_that_missed_the_sweep_too_gets_the_folder_again_on_its_receipt(tmp_path):
    """A CI run's recording lacked one agent's batch 1 and its whole sweep: the end batch's receipt
    says so, and the agent sends the folder once more before its mesh closes."""
    lose = {1}
    async with _site_and_cloud(tmp_path, 3, lambda value: decode(value).body["seq"] not in lose) as site:
        feed, writer = site.feed, site.writer
        (site.folder / "plans.json").write_text('{"plans": []}', encoding="utf-8")
        feed.open(site.mesh)
        for i in range(60):
            writer.write("iteration", run=1, t=i, global_response=[0.1 * i] * 60)
            if i % 20 == 19:
                feed.flush()
        writer.write("done", run=1)
        first = feed.seq
        feed.sweep()
        lose |= set(range(first, feed.seq))  # (before anything arrives: no await since the puts)
        assert await asyncio.wait_for(feed.confirm(), 10) == "complete"
        assert feed.seq > first + len(lose)  # the end batch, the folder again, another end
    done = write_agent_folders(site.recording, tmp_path / "cloud", load_mission(EXAMPLE))
    assert not done.missing
    rebuilt = agent_dir(tmp_path / "cloud" / "agents", 3)
    assert (rebuilt / "records.jsonl").read_bytes() == (site.folder / "records.jsonl").read_bytes()
    assert (rebuilt / "plans.json").read_text() == '{"plans": []}'


@pytest.mark.slow  # (real timers: a cut link's seconds)
async def test_an_agent_cut_off_from_its_recorder_as_it_ends_sends_its_folder_once_the_link_is_back(
    tmp_path, monkeypatch
):
    """Chaos seeds 4500 and 4501: a site's agents ended their mission while their uplink was cut,
    found no receipt and ended; the cloud never got their last lines. Not being stopped, an agent
    now asks again until the recorder answers (``LINK_BACK_S`` at most); a stopped one does not."""
    monkeypatch.setattr(records_feed, "RECEIPT_S", 0.3)  # (the waits scaled down: the fast tier's minute)
    cut = asyncio.Event()  # (set: whatever the agent sends is lost on the way)
    async with _site_and_cloud(tmp_path, 2, lambda _value: not cut.is_set()) as site:
        feed, writer = site.feed, site.writer
        feed.open(site.mesh)
        writer.write("planned", run=1)
        feed.flush()
        await asyncio.sleep(0.3)  # the recorder's hello comes back
        cut.set()
        for i in range(30):
            writer.write("iteration", run=1, t=i, global_response=[0.1 * i] * 60)
        writer.write("outcome", code=0)
        feed.sweep()
        assert await feed.confirm(patient=False) == "no receipt"  # a stopped agent: no waiting
        ending = asyncio.create_task(feed.confirm(patient=True))
        await asyncio.sleep(0.8)
        assert not ending.done()  # still asking, past the receipt wait a stopped agent gives up after
        cut.clear()  # the link is back
        assert await asyncio.wait_for(ending, 10) == "complete"
    write_agent_folders(site.recording, tmp_path / "cloud", load_mission(EXAMPLE))
    rebuilt = agent_dir(tmp_path / "cloud" / "agents", 2)
    assert (rebuilt / "records.jsonl").read_bytes() == (site.folder / "records.jsonl").read_bytes()


async def test_with_no_recorder_the_agent_does_not_wait_for_a_receipt(tmp_path):
    keys = KeySpace("paper")
    folder = agent_dir(tmp_path / "agents", 5)
    folder.mkdir(parents=True)
    feed = RecordsFeed(keys, 5, folder)
    hub, locators = await open_hub()
    agent = await open_peer(locators)
    try:
        feed.open(agent)
        feed.sweep()
        loop = asyncio.get_running_loop()
        started = loop.time()
        assert await feed.confirm() == "no recorder"
        assert loop.time() - started < 0.5  # (no receipt wait of RECEIPT_S)
    finally:
        for mesh in (agent, hub):
            await mesh.close()


def test_a_receipt_names_the_holes_and_the_missing_files_and_ignores_a_foreign_batch():
    keys = KeySpace("paper")
    receipts = Receipts(keys)
    key = keys.records(4)

    def batch(seq, at, text, files=None, end=None, sender=4, mission="paper"):
        body = {"seq": seq, "at": at, "text": text, "files": files or {}}
        if end is not None:
            body["end"] = end
        return pack(mission, 0, 0, sender, body)

    hello = receipts.take(key, batch(0, 0, b"a" * 10, {"plans.json": b"{}"}))  # the first: "a recorder follows"
    assert hello is not None and hello[0] == keys.receipt(4) and decode(hello[1]).body == {"hello": True}
    assert receipts.take(key, batch(1, 20, b"b" * 5)) is None  # (no end: nothing to answer)
    assert receipts.take(key, batch(2, 10, b"x" * 10, sender=5)) is None  # put under drone 4's key by drone 5
    assert receipts.take(key, batch(3, 10, b"x" * 10, mission="other")) is None
    assert receipts.take(key, b"\x00 not msgpack") is None
    answer = receipts.take(key, batch(4, 25, b"", end={"size": 25, "files": ["plans.json", "flight.json"]}))
    assert answer is not None and answer[0] == keys.receipt(4)
    body = decode(answer[1]).body
    assert body == {"end": 4, "complete": False, "holes": [[10, 20]], "missing": ["flight.json"]}
    receipts.take(key, batch(5, 10, b"c" * 10, {"flight.json": b"{}"}))
    again = receipts.take(key, batch(6, 25, b"", end={"size": 25, "files": ["plans.json", "flight.json"]}))
    assert again is not None and decode(again[1]).body["complete"] is True
