"""Zenoh session configuration: mode, endpoints, scouting, lease, and room for security.

A ``MeshConfig`` is a plain value; ``to_zenoh()`` turns it into a ``zenoh.Config`` with the
same JSON5 keys ``zenohd`` uses. The defaults are the safe ones for a testbed: multicast
scouting off (explicit endpoints only), and a 2 s lease so that a hung or cut-off peer is
noticed in seconds instead of Zenoh's default ten. (1 s was tried first: on a 2-core host
with 60 agent processes starting, links of living peers expired; see ``membership`` for how a
link that expires and reopens is told from a departure.)

Zenoh's shared memory is always off. By default Zenoh 1.10 copies every payload of 3072 bytes or
more into a shared-memory pool when both ends are on one host, and the receiver drops it silently
when it cannot take the buffer in time (a busy host, eclipse-zenoh/zenoh#2628): a chaos run's
recording lacked every records batch over that size from one of ten agents, while its smaller
batches and its telemetry arrived. Loopback TCP carries the same bytes reliably, and no process
maps Zenoh's 16 MB pool.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:  # (imported by to_zenoh: the command line reads these values without Zenoh)
    import zenoh

Mode = Literal["peer", "client", "router"]

DEFAULT_LEASE_MS = 2000
"""Lease of every link: a peer silent for this long is declared gone (tokens vanish)."""

DEFAULT_KEEP_ALIVE = 4
"""Keep-alives per lease (Zenoh's default), so one lost keep-alive does not drop a link."""

RECONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How soon a closed link to a configured endpoint is tried again (Zenoh's default: 1 s, then 2,
4). A member paused past the lease comes back by reconnecting, and must within ``CONFIRM_S``: a
first try that fails under a busy host put the next one 1 s later and the one after 2 s more."""


class MeshConfigError(ValueError):
    """A configuration Zenoh refuses; ``str()`` names the key."""


@dataclass(frozen=True)
class MeshConfig:
    """How one process joins the mesh.

    ``settings`` holds any further JSON5 keys (``transport/link/tls/...``,
    ``transport/auth/usrpwd/...``, ``access_control``): the security profiles of ``deploy/``
    are applied through it, after ``config_file`` and before the explicit fields.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    lease_ms: int = DEFAULT_LEASE_MS
    admin_space: bool = False
    config_file: Path | None = None
    settings: dict[str, Any] = field(default_factory=dict)

    def to_zenoh(self) -> zenoh.Config:
        import zenoh

        if self.config_file is not None:
            try:
                config = zenoh.Config.from_file(str(self.config_file))
            except Exception as exc:  # zenoh raises ZError for both unreadable and invalid files
                raise MeshConfigError(f"zenoh config {self.config_file}: {exc}") from exc
        else:
            config = zenoh.Config()
        entries: list[tuple[str, Any]] = list(self.settings.items())
        entries.append(("mode", self.mode))
        if self.listen or self.config_file is None:
            entries.append(("listen/endpoints", list(self.listen)))
        if self.connect or self.config_file is None:
            entries.append(("connect/endpoints", list(self.connect)))
        entries += [
            ("scouting/multicast/enabled", self.multicast_scouting),
            ("scouting/gossip/enabled", self.gossip_scouting),
            ("transport/link/tx/lease", self.lease_ms),
            ("transport/link/tx/keep_alive", DEFAULT_KEEP_ALIVE),
            ("connect/retry", RECONNECT_RETRY),
            # A put blocked on a dead link gives up after one lease (Zenoh's default: 5 s).
            ("transport/link/tx/queue/congestion_control/block/wait_before_close", self.lease_ms * 1000),
            ("transport/shared_memory/enabled", False),  # (reliability over speed: see the module)
        ]
        if self.admin_space:
            entries.append(("adminspace/enabled", True))
        for key, value in entries:
            try:
                config.insert_json5(key, json.dumps(value))
            except Exception as exc:
                raise MeshConfigError(f"zenoh config key {key!r} = {value!r}: {exc}") from exc
        return config
