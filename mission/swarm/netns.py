"""``swarmsense emulate --netns NAME``: the emulated drones in a network namespace of their own.

Stock Tello programs (djitellopy's ``Tello()`` binds ``0.0.0.0:8889`` and ``0.0.0.0:8890``) cannot
share a host with a drone emulated on ``127.0.0.x:8889``. Put the drones in a namespace joined
to this host by a veth pair, with the fleet's hosts as the namespace's addresses, and any Tello
program on this host flies them as it would fly drones on the lab's Wi-Fi: commands to
``<host>:8889``, state back to its port 8890, video to 11111.

The namespace and its veth pair exist exactly as long as the command: they are removed when
it ends (normally, on SIGINT or SIGTERM, or on an error), and so is the emulator inside.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence

STOP_S = 10.0


class NetnsError(RuntimeError):
    """The namespace cannot be made (not root, no ``ip``, unusable hosts); ``str()`` says why."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if check and done.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {done.stderr.strip() or done.returncode}")
    return done


def plan_addresses(hosts: Sequence[str]) -> tuple[str, int]:
    """(this host's address on the veth, prefix length) for drones at ``hosts``: one /24 they all share."""
    try:
        addresses = [ipaddress.IPv4Address(h) for h in hosts]
    except ValueError as exc:
        raise NetnsError(f"every drone host must be an IPv4 address ({exc})") from None
    for address in addresses:
        if address.is_loopback:
            raise NetnsError(
                f"drone host {address} is a loopback address, which only its own namespace can reach; give the "
                "fleet addresses of one /24 outside 127.0.0.0/8 (e.g. 10.222.0.1, 10.222.0.2, ...)"
            )
    networks = {ipaddress.IPv4Network(f"{a}/24", strict=False) for a in addresses}
    if len(networks) != 1:
        raise NetnsError(f"the drone hosts must share one /24 network, not {sorted(str(n) for n in networks)}")
    (network,) = networks
    gateway = network.network_address + 254
    if gateway in addresses:
        raise NetnsError(f"{gateway} is this host's side of the veth pair; no drone may use it")
    return str(gateway), 24


def _without_netns(argv: Sequence[str]) -> list[str]:
    out: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--netns":
            skip = True
        elif not arg.startswith("--netns="):
            out.append(arg)
    return out


def emulate_in_namespace(name: str, hosts: Sequence[str], argv: Sequence[str]) -> int:
    """Make namespace ``name`` with the drones' addresses, run ``swarmsense <argv>`` (without
    ``--netns``) inside it until it ends or this process is told to stop; then remove it all."""
    if os.geteuid() != 0:
        raise NetnsError("network namespaces need root")
    if shutil.which("ip") is None:
        raise NetnsError("iproute2's `ip` is not installed")
    if not name.replace("-", "").replace("_", "").isalnum() or len(name) > 10:
        raise NetnsError(f"{name!r}: a name of at most 10 letters, digits, - or _")
    gateway, prefix = plan_addresses(hosts)
    if name in _ip("netns", "list").stdout.split():
        raise NetnsError(f"namespace {name} exists already; pick another name or `ip netns del {name}`")
    outside, inside = f"{name}-h", f"{name}-n"
    child: subprocess.Popen | None = None
    stopping = False

    def stop(signum: int, frame: object) -> None:
        nonlocal stopping
        stopping = True
        if child is not None and child.poll() is None:
            child.send_signal(signal.SIGTERM)

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        _ip("netns", "add", name)
        _ip("link", "add", outside, "type", "veth", "peer", "name", inside)
        _ip("link", "set", inside, "netns", name)
        _ip("addr", "add", f"{gateway}/{prefix}", "dev", outside)
        _ip("link", "set", outside, "up")
        _ip("netns", "exec", name, "ip", "link", "set", "lo", "up")
        for host in hosts:
            _ip("netns", "exec", name, "ip", "addr", "add", f"{host}/{prefix}", "dev", inside)
        _ip("netns", "exec", name, "ip", "link", "set", inside, "up")
        print(
            f"namespace {name}: drones at {' '.join(hosts)}; this host is {gateway} on {outside} "
            f"(removed when this command ends)",
            flush=True,
        )
        if not stopping:
            command = ["ip", "netns", "exec", name, sys.executable, "-m", "swarmsense", *_without_netns(argv)]
            child = subprocess.Popen(command)
            try:
                return child.wait()
            finally:
                if child.poll() is None:
                    child.send_signal(signal.SIGTERM)
                    try:
                        child.wait(STOP_S)
                    except subprocess.TimeoutExpired:
                        child.kill()
                        child.wait(STOP_S)
        return 130
    finally:
        for pid in _ip("netns", "pids", name, check=False).stdout.split():
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)  # nothing may outlive the namespace
        _ip("netns", "del", name, check=False)  # takes its end of the veth pair, and so the pair, with it
        _ip("link", "del", outside, check=False)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
