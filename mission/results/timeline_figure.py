"""The report's "who was in the air when" chart, drawn from ``mission.results.timeline``'s lanes.

Apart from the lanes so that only the report imports matplotlib: the launcher and the agents
assemble timelines too, and a process per drone should not pay for a plotting library.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Patch

from swarmsense.mission.results.timeline import STATE_COLOURS


def timeline_figure(path: Path, document: dict[str, Any]) -> Path:
    """A Gantt-like chart: one row per drone, its flying, sensing and holding over mission time."""
    lanes = (document.get("timeline") or {}).get("drones") or {}
    drones = sorted(lanes, key=int)
    fig, ax = plt.subplots(figsize=(9.5, 0.45 * max(len(drones), 3) + 1.4))
    for row, drone in enumerate(drones):
        for part in lanes[drone]:
            ax.barh(row, part["to_s"] - part["from_s"], left=part["from_s"], height=0.6,
                    color=STATE_COLOURS.get(part["state"], "#999999"))  # fmt: skip
    ax.set_yticks(range(len(drones)), [f"drone {d}" for d in drones])
    ax.invert_yaxis()
    ax.set_xlabel("mission time (s, drone clock, from the first takeoff)")
    mission_s = document.get("mission_s")
    title = "who was in the air when" + (f": {mission_s:.0f} s from the first takeoff to the last landing"
                                         if mission_s else "")  # fmt: skip
    ax.set_title(title)
    handles = [Patch(color=colour, label=state) for state, colour in STATE_COLOURS.items()]
    ax.legend(handles=handles, fontsize=8, loc="lower right", ncols=3)
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
