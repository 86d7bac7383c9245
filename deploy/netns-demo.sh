#!/usr/bin/env bash
# The edge-to-cloud deployment on one Linux machine: three "hosts" as network namespaces.
#
#   cloud  (10.201.1.1, 10.201.2.1): the cloud router, and the operator recording the mission (MCAP)
#   site-a (10.201.1.2): its router (connected to the cloud), drones 1-3 (emulated) and agents 1-3
#   site-b (10.201.2.2): its router (connected to the cloud), drones 4-5 (emulated) and agents 4-5
#   edge-6 (10.201.3.2), edge-7 (10.201.4.2): an edge device each, holding its drone (emulated) at
#          the Tello's own access-point address, 192.168.10.1 (local to the device's namespace: like
#          a drone's Wi-Fi, it reaches nowhere else), and its agent, which
#          connects to the cloud's router directly; its pictures reach the cloud over the mesh
#
# Everything runs with the security profile of `swarmsense deploy secure` (mTLS, users and
# passwords, access control; no plain TCP). The mission (deploy/netns-mission.toml) is planned
# with EPOS across the three hosts and flown; while all five drones are in the air the link
# between site A and the cloud is cut, then restored. The cloud then writes the run's report from
# its recording alone (swarmsense report --recording), the script checks the run
# (deploy/netns_check.py) and tears everything down. Exit 0 when every check passes.
#
# Usage (as root): deploy/netns-demo.sh [WORKDIR]     environment: PYTHON (a Python with swarmsense
# installed; default python3), SPEED (x10), CUT_S (8: longer than the 2 s lease + the 3 s confirmation),
# CUT_AFTER (1: seconds from the last takeoff to the cut; bench/chaos.py draws both)
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PYTHON="${PYTHON:-python3}"
SPEED="${SPEED:-10}"
CUT_S="${CUT_S:-8}"
CUT_AFTER="${CUT_AFTER:-1}"
WORK="${1:-$(mktemp -d /tmp/swarmsense-netns.XXXXXX)}"
MISSION="$HERE/netns-mission.toml"
TAG="ss$(( $$ % 100000 ))"
CLOUD="${TAG}cloud"; SITE_A="${TAG}a"; SITE_B="${TAG}b"; EDGE_6="${TAG}e6"; EDGE_7="${TAG}e7"
HOSTS=("$CLOUD" "$SITE_A" "$SITE_B" "$EDGE_6" "$EDGE_7")
PIDS=()

say() { printf '[netns-demo %s] %s\n' "$(date +%T)" "$*"; }
ss() { "$PYTHON" -m swarmsense "$@"; }
in_ns() { local ns="$1"; shift; ip netns exec "$ns" "$@"; }

# Every process inside the run's namespaces. The PIDs recorded below are those of the backgrounded
# `ip netns exec` wrappers' shells; a wrapper's death does not end the Python process under it.
ns_pids() { for ns in "${HOSTS[@]}"; do ip netns pids "$ns" 2>/dev/null || true; done; }

cleanup() {
  local code=$?
  for pid in "${PIDS[@]}" $(ns_pids); do kill -TERM "$pid" 2>/dev/null || true; done
  for _ in $(seq 50); do
    local alive=0
    for pid in "${PIDS[@]}" $(ns_pids); do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.1
  done
  for pid in "${PIDS[@]}" $(ns_pids); do kill -KILL "$pid" 2>/dev/null || true; done
  for ns in "${HOSTS[@]}"; do ip netns del "$ns" 2>/dev/null || true; done
  say "torn down (work folder: $WORK)"
  exit "$code"
}
trap cleanup EXIT INT TERM

# Waits (bounded) until FILE contains TEXT.
wait_for() {
  local file="$1" text="$2" seconds="$3"
  for _ in $(seq $(( seconds * 10 ))); do
    grep -q -- "$text" "$file" 2>/dev/null && return 0
    sleep 0.1
  done
  say "timed out after ${seconds} s waiting for '$text' in $file"
  return 1
}

[ "$(id -u)" = 0 ] || { echo "netns-demo: needs root (ip netns)" >&2; exit 2; }
mkdir -p "$WORK/logs"
LOGS="$WORK/logs"

say "hosts: ${HOSTS[*]}"
for ns in "${HOSTS[@]}"; do
  ip netns add "$ns"
  ip -n "$ns" link set lo up
done
# A veth pair from the cloud to host NS (interfaces cloud-side CIF, host-side HIF), subnet 10.201.N.0/24.
link_to_cloud() {
  local ns="$1" cif="$2" hif="$3" n="$4"
  ip link add "$cif" netns "$CLOUD" type veth peer name "$hif" netns "$ns"
  ip -n "$CLOUD" addr add "10.201.$n.1/24" dev "$cif"
  ip -n "$ns" addr add "10.201.$n.2/24" dev "$hif"
  ip -n "$CLOUD" link set "$cif" up
  ip -n "$ns" link set "$hif" up
}
link_to_cloud "$SITE_A" "${TAG}ca" "${TAG}ac" 1
link_to_cloud "$SITE_B" "${TAG}cb" "${TAG}bc" 2
link_to_cloud "$EDGE_6" "${TAG}c6" "${TAG}6c" 3
link_to_cloud "$EDGE_7" "${TAG}c7" "${TAG}7c" 4
# Each edge device's drone: the Tello's access point, 192.168.10.1, local to the device (its
# loopback: no route leads there from anywhere else, as a drone's Wi-Fi reaches only its device).
for ns in "$EDGE_6" "$EDGE_7"; do
  ip -n "$ns" addr add 192.168.10.1/32 dev lo
done

say "security profile"
ss deploy secure "$MISSION" --out "$WORK/secure" --router-host 10.201.1.1 --router-host 10.201.2.1 \
  --router-host 10.201.3.1 --router-host 10.201.4.1 --router-host 127.0.0.1 --connect tls/127.0.0.1:7447 \
  > "$LOGS/deploy-secure.log"
SECURE="$WORK/secure"

say "cloud: router and operator recording"
in_ns "$CLOUD" "$PYTHON" -m swarmsense router --config "$SECURE/router.json5" \
  --listen tls/10.201.1.1:7447 --listen tls/10.201.2.1:7447 --listen tls/10.201.3.1:7447 \
  --listen tls/10.201.4.1:7447 > "$LOGS/router-cloud.log" 2>&1 &
PIDS+=($!)
wait_for "$LOGS/router-cloud.log" "listening on" 30
in_ns "$CLOUD" "$PYTHON" -m swarmsense watch netns --config "$SECURE/operator.json5" \
  --connect tls/10.201.1.1:7447 --snapshot --record "$WORK/cloud-recording.mcap" > "$LOGS/watch.log" 2>&1 &
WATCH=$!
PIDS+=($WATCH)

AGENTS=()
start_site() {
  local ns="$1" cloud="$2"; shift 2
  in_ns "$ns" "$PYTHON" -m swarmsense router --config "$SECURE/router.json5" \
    --listen tls/127.0.0.1:7447 --connect "tls/$cloud:7447" > "$LOGS/router-$ns.log" 2>&1 &
  PIDS+=($!)
  wait_for "$LOGS/router-$ns.log" "listening on" 30
  local drones=()
  for k in "$@"; do drones+=(--drone "$k"); done
  # Each site's drones fly in a room of their own: one emulator, one airspace, its own log.
  in_ns "$ns" "$PYTHON" -m swarmsense emulate "$MISSION" "${drones[@]}" --speed "$SPEED" \
    --log "$WORK/airspace-$ns.json" > "$LOGS/emulator-$ns.log" 2>&1 &
  PIDS+=($!)
  wait_for "$LOGS/emulator-$ns.log" "emulating" 30
  for k in "$@"; do
    in_ns "$ns" "$PYTHON" -m swarmsense agent "$MISSION" --drone "$k" --config "$SECURE/agent-$k.json5" \
      --speed "$SPEED" --out "$WORK/agents" > "$LOGS/agent-$k.log" 2>&1 &
    PIDS+=($!)
    AGENTS+=("$k:$!")
  done
}
say "site A: router, drones 1-3, agents 1-3"
start_site "$SITE_A" 10.201.1.1 1 2 3
say "site B: router, drones 4-5, agents 4-5"
start_site "$SITE_B" 10.201.2.1 4 5

# An edge device: its drone at 192.168.10.1, its agent connected to the cloud's router.
start_edge() {
  local ns="$1" cloud="$2" k="$3"
  in_ns "$ns" "$PYTHON" -m swarmsense emulate "$MISSION" --drone "$k" --speed "$SPEED" \
    --log "$WORK/airspace-$ns.json" > "$LOGS/emulator-$ns.log" 2>&1 &
  PIDS+=($!)
  wait_for "$LOGS/emulator-$ns.log" "emulating" 30
  in_ns "$ns" "$PYTHON" -m swarmsense agent "$MISSION" --drone "$k" --config "$SECURE/agent-$k.json5" \
    --connect "tls/$cloud:7447" --speed "$SPEED" --out "$WORK/agents" > "$LOGS/agent-$k.log" 2>&1 &
  PIDS+=($!)
  AGENTS+=("$k:$!")
}
say "edge devices: drone 6 and its agent, drone 7 and its agent (each drone at 192.168.10.1)"
start_edge "$EDGE_6" 10.201.3.1 6
start_edge "$EDGE_7" 10.201.4.1 7

say "planning across the three hosts, then flying"
for k in 1 2 3 4 5 6 7; do
  wait_for "$WORK/agents/agent-$k/records.jsonl" '"kind": "takeoff"' 120
done
sleep "$CUT_AFTER"
CUT_AT=$(date +%s.%N)
say "cutting the link site A <-> cloud for ${CUT_S} s"
ip -n "$CLOUD" link set "${TAG}ca" down
sleep "$CUT_S"
RESTORED_AT=$(date +%s.%N)
ip -n "$CLOUD" link set "${TAG}ca" up
say "link restored"

FAILED=0
: > "$WORK/exit-codes.txt"
for entry in "${AGENTS[@]}"; do
  k="${entry%%:*}"; pid="${entry##*:}"
  code=0
  for _ in $(seq 1800); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done  # at most 180 s
  if kill -0 "$pid" 2>/dev/null; then
    say "agent $k still running after 180 s"; code=124
  else
    wait "$pid" || code=$?
  fi
  echo "$k $code" >> "$WORK/exit-codes.txt"
  [ "$code" = 0 ] || FAILED=1
done
# Ends the Python processes in namespace NS whose command line has TEXT (TERM to the process
# itself: the recorded PIDs are the wrappers'), waiting for each at most 10 s.
stop_in_ns() {
  local ns="$1" text="$2"
  for pid in $(ip netns pids "$ns" 2>/dev/null); do
    if tr '\0' ' ' < "/proc/$pid/cmdline" 2>/dev/null | grep -q "$text"; then
      kill -TERM "$pid" 2>/dev/null || true
      for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    fi
  done
}
sleep 1  # the agents' last records and telemetry reach the cloud recording
kill -TERM "$WATCH" 2>/dev/null || true
stop_in_ns "$CLOUD" "swarmsense watch"  # (its recording is whole once it has stopped)
# Each site's emulator writes its command and airspace log as it stops.
for ns in "$SITE_A" "$SITE_B" "$EDGE_6" "$EDGE_7"; do stop_in_ns "$ns" "swarmsense emulate"; done

say "the cloud's report, from its recording alone (the agents' records stay at the sites)"
ss report "$WORK/cloud" --recording "$WORK/cloud-recording.mcap" --mission "$MISSION" \
  > "$LOGS/cloud-report.log" 2>&1 || FAILED=1

say "one host for comparison: the same EPOS phase with every agent on loopback"
ss launch "$MISSION" --plan-only --out "$WORK/one-host" > "$LOGS/one-host.log" 2>&1 || FAILED=1

say "checking"
"$PYTHON" "$HERE/netns_check.py" "$WORK" --cut "$CUT_AT" --restore "$RESTORED_AT" --site-a 1,2,3 --site-b 4,5 \
  --edge 6,7 --airspaces "$SITE_A,$SITE_B" --edge-airspaces "$EDGE_6,$EDGE_7" || FAILED=1
[ "$FAILED" = 0 ] && say "PASS" || say "FAIL (logs in $LOGS)"
exit "$FAILED"
