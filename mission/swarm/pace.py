"""What an emulated fleet costs this machine, measured by each launch and read by the next.

A fleet clock (``drivers.clock``) makes the time factor a target: a machine that cannot keep it
slows the emulated world down rather than break it. Slowing down is safe but can surprise: a
mission meant for three minutes takes ten. So each emulated launch measures its cost (the CPU
its child processes used, per drone and per unit of the factor achieved) into a small file in
the user's cache, and the next launch, before it starts anything, says when the fleet it is
asked for would need more cores than the machine has at the factor asked, and what factor to
expect instead. A measure, not a guess: with no earlier launch on the machine nothing is said.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

PACE_ENV = "SWARMSENSE_PACE"
"""Overrides where the measure is kept (tests point it into their own folder)."""
WARN_BELOW = 0.8
"""A fleet is said to be too large when the factor expected is under this share of the one asked."""


@dataclass(frozen=True)
class Pace:
    """One launch's measure: ``cores_per_drone`` CPU cores one drone needed per unit of time factor."""

    cores_per_drone: float
    drones: int
    requested: float
    achieved: float

    def expected_factor(self, drones: int, factor: float, cores: int) -> float:
        """The factor ``drones`` at ``factor`` should reach on ``cores`` cores (at most the one asked)."""
        need = self.cores_per_drone * drones * factor
        return factor if need <= cores else factor * cores / need

    def warning(self, drones: int, factor: float, cores: int) -> str | None:
        """A line for the start of a launch when the machine cannot keep ``factor``; None when it can."""
        expected = self.expected_factor(drones, factor, cores)
        if expected >= WARN_BELOW * factor:
            return None
        need = self.cores_per_drone * drones * factor
        return (
            f"{drones} emulated drones at x{factor:g} need about {need:.1f} CPU cores here and this machine has "
            f"{cores}: expect about x{expected:.0f} (the emulated world slows down, nothing breaks; measured "
            f"{self.cores_per_drone * 1000:.2f} ms of CPU per drone per drone-second by the last launch: "
            f"{self.drones} drones, x{self.achieved:g} of x{self.requested:g})"
        )


def launches_held(pace: Pace | None, drones: int, factor: float, cores: int) -> int:
    """How many launches of ``drones`` at ``factor`` this machine holds at once at full speed, by the
    last measure (at least 1; 1 with no measure yet: nothing is guessed)."""
    if pace is None:
        return 1
    return max(1, int(cores // (pace.cores_per_drone * max(1, drones) * factor)))


def measure(cpu_s: float, wall_s: float, drones: int, requested: float, achieved: float | None) -> Pace | None:
    """The measure of a launch whose children used ``cpu_s`` over ``wall_s`` (None if it says nothing)."""
    if achieved is None or achieved <= 0 or wall_s <= 0 or drones <= 0 or cpu_s <= 0:
        return None
    return Pace(cpu_s / wall_s / (drones * achieved), drones, requested, achieved)


def pace_file() -> Path:
    if os.environ.get(PACE_ENV):
        return Path(os.environ[PACE_ENV])
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "swarmsense" / "pace.json"


def load(path: Path | None = None) -> Pace | None:
    """The last measure (None: none yet, or a file that is not one: it is only advice)."""
    try:
        data = json.loads((path or pace_file()).read_text(encoding="utf-8"))
        pace = Pace(float(data["cores_per_drone"]), int(data["drones"]), float(data["requested"]),
                    float(data["achieved"]))  # fmt: skip
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return pace if pace.cores_per_drone > 0 else None


def save(pace: Pace, path: Path | None = None) -> None:
    """Keep ``pace`` for the next launch (a cache that cannot be written is no error)."""
    path = path or pace_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(f"{path.name}.{os.getpid()}.part")  # (launches at once: each writes whole)
        part.write_text(json.dumps(asdict(pace)) + "\n", encoding="utf-8")
        part.replace(path)
    except OSError:
        pass
