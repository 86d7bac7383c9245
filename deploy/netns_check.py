"""Checks a run of ``deploy/netns-demo.sh``; prints what it measured; exit 0 when all pass.

Standalone (JSON, and the cloud's MCAP recording through swarmsense's reader), so that it
reads the run folder wherever it was written:

* every agent exited 0, every line of its records parses, and each drone's last trip ended on
  the ground (landed, or at its battery reserve);
* every EPOS round an agent completed has its trip in the records;
* both sites kept flying while site A was cut off from the cloud (flight events of each site
  between the cut and the restore);
* the cloud's recording got site B's telemetry during the cut and none of site A's, and site
  A's telemetry again after the restore; and cell pictures (JPEG) from both sites and from
  each edge device's drone (at its own access point's 192.168.10.1);
* the cloud's report, written from its recording alone, has every agent's records byte for byte
  and counts every drone's sensing;
* some site's drones were in the air together, and no room logged a conflict;
* the first round chose the plans the same mission chooses with every agent on one host, and
  the EPOS phase across the three hosts against one host; how soon site A was heard again.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DETECTION_S = 2.0
"""After the cut, the cloud may still get what was already in flight; by then it must stop (lease 2 s)."""


def records(path: Path) -> list[dict]:
    lines = path.read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def recorded(path: Path) -> list[dict]:
    """The cloud's MCAP recording as ``{"key", "time", "sender", "body"}`` (a frame's JPEG in ``jpeg``)."""
    from swarmsense.mission.live.mcap_recording import recorded_messages

    return [
        {"key": topic, "time": log_ns / 1e9, "sender": message["sender"], "body": message["body"]}
        for topic, _, log_ns, message in recorded_messages(path)
        if "sender" in message
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("work", type=Path)
    parser.add_argument("--cut", type=float, required=True)
    parser.add_argument("--restore", type=float, required=True)
    parser.add_argument("--site-a", required=True)
    parser.add_argument("--site-b", required=True)
    parser.add_argument("--edge", default="", help="the drones each on an edge device of its own")
    parser.add_argument("--airspaces", default="", help="the sites' namespaces: airspace-<ns>.json in WORK")
    parser.add_argument("--edge-airspaces", default="", help="the edge devices' namespaces (one drone each)")
    args = parser.parse_args()
    site_a = [int(k) for k in args.site_a.split(",")]
    site_b = [int(k) for k in args.site_b.split(",")]
    edge = [int(k) for k in args.edge.split(",") if k]
    everyone = site_a + site_b + edge
    failures: list[str] = []

    def check(ok: bool, what: str) -> None:
        print(("ok    " if ok else "FAIL  ") + what)
        if not ok:
            failures.append(what)

    codes = dict(line.split() for line in (args.work / "exit-codes.txt").read_text().splitlines())
    check(all(code == "0" for code in codes.values()), f"every agent exited 0 ({codes})")
    by_agent: dict[int, list[dict]] = {}
    for k in everyone:
        try:
            by_agent[k] = records(args.work / "agents" / f"agent-{k}" / "records.jsonl")
        except (OSError, ValueError) as exc:
            check(False, f"agent {k}'s records parse ({exc})")
            continue
        recs = by_agent[k]
        flights = [r for r in recs if r["event"] == "flight"]
        flown = [f for f in flights if f["status"] != "skipped"]  # a later round may keep it on the ground
        # Landed, or stopped at the battery reserve (it lands where it is): both end on the ground.
        # (Waits for the airspace hover; over two rounds a drone can reach its reserve.)
        last = flown[-1] if flown else {}
        at_reserve = last.get("status") == "stopped" and last.get("error") == "battery reserve"
        down = last.get("status") == "landed" or at_reserve
        check(down, f"drone {k}'s last trip ended on the ground ({last.get('status')}, {last.get('error')})")
        done_runs = {r["run"] for r in recs if r["event"] == "done"}
        flown_runs = {r["run"] for r in flights}
        check(done_runs <= flown_runs, f"agent {k}: a trip for every completed round {sorted(done_runs)}")
        rounds = [(r["run"], r["members"], r["reason"][:60]) for r in recs if r["event"] == "round"]
        print(f"      agent {k} rounds: {rounds}")

    def flying_between(agents: list[int], start: float, end: float) -> int:
        return sum(
            1 for k in agents for r in by_agent.get(k, []) if r["event"] == "flight-event" and start < r["time"] < end
        )

    def airborne_at(agents: list[int], at: float) -> list[int]:
        """The site's drones in the air at ``at`` (their own records: a takeoff not yet landed)."""
        up = []
        for k in agents:
            kinds = [r["kind"] for r in by_agent.get(k, []) if r["event"] == "flight-event" and r["time"] < at]
            last = next((kind for kind in reversed(kinds) if kind in ("takeoff", "landed", "failure")), None)
            if last == "takeoff":
                up.append(k)
        return up

    # What depends on the moment of the cut (bench/chaos.py draws it) is judged against what each
    # site's own records say it did then: a site whose drones had all landed sends no telemetry.
    for name, agents in (("A", site_a), ("B", site_b)):
        count = flying_between(agents, args.cut, args.restore)
        up = airborne_at(agents, args.cut)
        check(count > 0 or not up, f"site {name} kept flying during the cut ({count} flight events; in the air: {up})")

    recording = recorded(args.work / "cloud-recording.mcap")
    telemetry = [r for r in recording if r["key"].endswith("/telemetry")]

    def samples(agents: list[int], start: float, end: float) -> int:
        return sum(1 for r in telemetry if r["sender"] in agents and start < r["time"] < end)

    def sent(agents: list[int], start: float, end: float) -> int:
        """Telemetry samples the site's agents wrote in their own records (what they sent) then."""
        own = [r for k in agents for r in by_agent.get(k, []) if r["event"] == "telemetry"]
        return sum(1 for r in own if start < r["time"] < end)

    during_a = samples(site_a, args.cut + DETECTION_S, args.restore)
    during_b = samples(site_b, args.cut + DETECTION_S, args.restore)
    after_a = samples(site_a, args.restore, float("inf"))
    sent_b = sent(site_b, args.cut + DETECTION_S, args.restore)
    sent_a_after = sent(site_a, args.restore, float("inf"))
    check(
        during_b > 0 or sent_b == 0, f"the cloud got site B's telemetry during the cut ({during_b} samples of {sent_b})"
    )
    check(during_a == 0, f"the cloud got none of site A's telemetry during the cut ({during_a} samples)")
    check(
        after_a > 0 or sent_a_after == 0,
        f"site A's telemetry reached the cloud again after the restore ({after_a} samples of {sent_a_after})",
    )

    # The sensor data: each site's cell pictures (JPEG) in the cloud's recording, readable.
    frames = [r for r in recording if r["key"].endswith("/frame")]
    readable = [r for r in frames if r["body"]["jpeg"][:2] == b"\xff\xd8"]
    frames_a = sum(r["sender"] in site_a for r in readable)
    frames_b = sum(r["sender"] in site_b for r in readable)
    check(frames_a > 0 and frames_b > 0, f"the cloud recorded pictures from both sites (A {frames_a}, B {frames_b})")
    frames_edge = {k: sum(r["sender"] == k for r in readable) for k in edge}
    check(all(frames_edge.values()), f"the cloud recorded pictures from each edge device's drone ({frames_edge})")
    check(len(readable) == len(frames), f"every recorded picture is a JPEG ({len(readable)} of {len(frames)})")
    frame_bytes = [len(r["body"]["jpeg"]) for r in readable]

    # The cloud's own report, from the recording alone: every agent's records as the agent wrote
    # them (what the cut kept from the cloud came with the agent's last sweep), all the sensing.
    cloud = args.work / "cloud"
    same = [
        k for k in everyone
        if (cloud / "agents" / f"agent-{k}" / "records.jsonl").is_file()
        and (cloud / "agents" / f"agent-{k}" / "records.jsonl").read_bytes()
        == (args.work / "agents" / f"agent-{k}" / "records.jsonl").read_bytes()
    ]  # fmt: skip
    check(same == everyone, f"the cloud's recording holds every agent's records, byte for byte ({same})")
    try:
        cloud_run = json.loads((cloud / "results.json").read_text())
    except (OSError, ValueError) as exc:
        cloud_run = {}
        check(False, f"the cloud wrote results.json from its recording ({exc})")
    sensed = sum(r["seconds"] for recs in by_agent.values() for r in recs if r.get("kind") == "sensed")
    cloud_sensed = sum(cloud_run.get("sensed_s", []))
    check(
        abs(cloud_sensed - sensed) < 1e-6 and sensed > 0,
        f"the cloud's results count every drone's sensing ({cloud_sensed:.1f} s; the agents' records: {sensed:.1f} s)",
    )
    check((cloud / "report" / "index.html").is_file(), "the cloud's report page was written")

    # The air: each site's drones flew at once in their room, and never came too close.
    airspaces = {}
    for ns in filter(None, args.airspaces.split(",")):
        try:
            airspaces[ns] = json.loads((args.work / f"airspace-{ns}.json").read_text())["airspace"]
        except (OSError, ValueError, KeyError) as exc:
            check(False, f"site {ns}'s airspace log reads ({exc})")
            continue
        conflicts = airspaces[ns]["conflicts"]
        check(conflicts == [], f"no airspace conflict at site {ns} ({len(conflicts)} conflicts)")
    # Drones flew at once in a room (whether a site's two do depends on the plans chosen, and how far
    # apart their clearances keep them).
    together = {ns: a["min_separation_cm"] for ns, a in airspaces.items()}
    check(any(v is not None for v in together.values()), f"a site's drones were in the air together ({together})")
    for ns in filter(None, args.edge_airspaces.split(",")):  # one drone each: no neighbour to meet
        try:
            conflicts = json.loads((args.work / f"airspace-{ns}.json").read_text())["airspace"]["conflicts"]
        except (OSError, ValueError, KeyError) as exc:
            check(False, f"edge device {ns}'s airspace log reads ({exc})")
            continue
        check(conflicts == [], f"no airspace conflict at edge device {ns} ({len(conflicts)} conflicts)")

    # Site A's telemetry back at the cloud: how long after the restore the first sample came.
    back = min((r["time"] for r in telemetry if r["sender"] in site_a and r["time"] > args.restore), default=None)
    reconnect_s = None if back is None else back - args.restore

    one_host_run = json.loads((args.work / "one-host" / "results.json").read_text())
    expected = {d["id"]: d["plan_index"] for d in one_host_run["drones"]}
    chosen = {}
    for k in everyone:
        last = [r for r in by_agent.get(k, []) if r["event"] == "iteration" and r["run"] == 1]
        chosen[k] = last[-1]["selected"] if last else None
    check(chosen == expected, f"the first round chose what one host chooses ({chosen})")

    three = [
        next((r["epos_seconds"] for r in by_agent.get(k, []) if r["event"] == "done" and r["run"] == 1), None)
        for k in everyone
    ]
    one_host = one_host_run["epos"]["seconds"]
    three_hosts = max((s for s in three if s is not None), default=None)
    check(three_hosts is not None, "the first EPOS round completed across the three hosts")
    figures = {
        "epos_seconds_three_hosts": three_hosts,
        "epos_seconds_one_host": one_host,
        "cloud_samples_site_a_after_restore": after_a,
        "cloud_samples_site_b_during_cut": during_b,
        "site_a_telemetry_back_after_restore_s": reconnect_s,
        "cloud_frames_site_a": frames_a,
        "cloud_frames_site_b": frames_b,
        "cloud_frames_edge": frames_edge,
        "cloud_frame_bytes_mean": sum(frame_bytes) / len(frame_bytes) if frame_bytes else None,
        "airspace_conflicts": {ns: len(a["conflicts"]) for ns, a in airspaces.items()},
        "airspace_min_separation_cm": {ns: a["min_separation_cm"] for ns, a in airspaces.items()},
        "cut_at": args.cut,
        "restored_at": args.restore,
    }
    (args.work / "netns-results.json").write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
    print(f"      EPOS phase: {three_hosts} s across 3 hosts (secured, via 3 routers), {one_host:.3f} s on one host")
    print(f"      site A's telemetry back at the cloud {reconnect_s} s after the restore")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
