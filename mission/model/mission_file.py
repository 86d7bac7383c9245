"""The mission file (TOML), validated by pydantic.

A researcher edits this file more than any code, so every mistake must come back as one
line that names the field and the problem (``MissionError``), never a traceback.
"""

from __future__ import annotations

import csv
import functools
import itertools
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from swarmsense.agents.costs import GLOBAL_COSTS, LOCAL_COSTS, SCALINGS
from swarmsense.agents.params import MAX_CHILDREN
from swarmsense.drivers.base import AUTOLAND_S, LONGEST_SILENCE_S, SDK_PORT, SILENCE_MARGIN_S
from swarmsense.mission.model.power import PowerModel, power_model

if TYPE_CHECKING:  # (made on demand: a mission without traffic never imports them)
    from swarmsense.drivers.vehicles import Vehicles
    from swarmsense.mission.model.traffic import TrafficSource

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib


class MissionError(ValueError):
    """A mission file that cannot be used; ``str()`` is the one-line message for the user."""


MAX_SLOTS = 48
"""Slots of a mission at most (a plan's vector is slots x cells long)."""

TELLO_FULL_CHARGE_S = 5400.0
"""Time to charge an empty Tello battery full: about 90 min, as DJI gives it for its Tello Battery
Charging Hub (the figure is quoted from DJI's product listing; not measured here). A station's
default charging power is the pack's energy over this: 2.79 W for the 1100 mAh, 3.8 V pack."""


def _rows(values: list[float] | list[list[float]] | None) -> list[list[float]]:
    """Requirements as one list per slot: a plain list is a single slot's."""
    if not values:
        return []
    if isinstance(values[0], list):
        return [list(row) for row in values]
    return [list(values)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True)


class MissionInfo(_Section):
    id: str = Field(pattern=r"^[A-Za-z0-9_\-]+$", min_length=1, max_length=64)
    """Also the mesh key-space prefix (``swarmsense/<id>``), hence the restricted alphabet."""
    slots: int | None = Field(default=None, ge=1, le=MAX_SLOTS)
    """Time slots of the mission (``model.sorties``): a drone flies at most one sortie in each, and
    may charge at a station between them. Unset: one slot, today's one-sortie mission."""
    slot_s: float | None = Field(default=None, gt=0, le=86400)
    """Drone seconds per slot (required with ``slots`` > 1): slot k begins k x ``slot_s`` after the
    mission's start, and a sortie and the charge after it fit in it."""

    @property
    def slot_count(self) -> int:
        return self.slots or 1


class MapPad(_Section):
    """A Tello EDU mission pad on the map (its rocket along the map's +y): ``[[map.pads]]``."""

    id: int = Field(ge=1, le=8)
    x_cm: float
    y_cm: float


class MapSpec(_Section):
    width_cm: float = Field(gt=0)
    height_cm: float = Field(gt=0)
    rows: int = Field(ge=1, le=64)
    cols: int = Field(ge=1, le=64)
    sensing_height_cm: float = Field(default=40.0, gt=0)
    base_cell: int = 0
    requirements: list[float] | list[list[float]] | None = None
    """Hover seconds per cell (cell id = row x cols + col); with ``mission.slots``, one list per slot."""
    requirements_file: str | None = None
    """A CSV ``slot,cell,seconds`` (a header line, then one row per cell and slot that needs sensing;
    the rest need none), relative to the mission file: the requirements of a mission over slots."""
    density_file: str | None = None
    total_seconds: float | None = Field(default=None, gt=0)
    image: str | None = None
    """A picture of the map (PNG, JPEG; any size, stretched over it), relative to the mission file;
    default: a generated city map. Its bottom-left corner is cell 0's outer corner."""
    pads: list[MapPad] = Field(default_factory=list)
    """Mission pads on the map: where a drone without video (station mode) fixes its position."""
    traffic: str | None = None
    """Vehicles moving over the map (``mission.model.traffic``): ``"builtin"`` (a seeded model on the
    generated city's streets) or a CSV ``vehicle,t_s,x_cm,y_cm`` relative to the mission file."""
    traffic_seed: int = 2022
    """The built-in traffic's random seed: the same seed, the same vehicles."""
    vehicle_cm: tuple[float, float] | None = Field(default=None)
    """Every vehicle's (length, width) on the map; default: a 4.5 x 1.8 m car on a 7 m street, the
    generated city's street width (``traffic.vehicle_size``)."""
    from_traffic: bool = Field(default=False, exclude=True)
    """``requirements = "traffic"``: each cell's seconds from the vehicles that pass it (equation 1)."""

    @model_validator(mode="before")
    @classmethod
    def _requirements_from_traffic(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("requirements"), str):
            if data["requirements"] != "traffic":
                raise ValueError(
                    f'requirements: {data["requirements"]!r}: give a list, one list per slot, or "traffic"'
                )
            data = {k: v for k, v in data.items() if k != "requirements"}
            data["from_traffic"] = True
        return data

    @field_validator("vehicle_cm")
    @classmethod
    def _vehicle_size(cls, size: tuple[float, float] | None) -> tuple[float, float] | None:
        if size is not None and not all(math.isfinite(v) and v > 0 for v in size):
            raise ValueError(f"vehicle_cm: (length, width) must be positive numbers, got {list(size)}")
        return size

    @field_validator("requirements")
    @classmethod
    def _non_negative(cls, values: list[float] | list[list[float]] | None) -> list[float] | list[list[float]] | None:
        rows = _rows(values)
        for slot, row in enumerate(rows):
            for index, value in enumerate(row):
                if not math.isfinite(value) or value < 0:
                    where = f"of cell {index}" if len(rows) == 1 else f"of slot {slot}, cell {index}"
                    raise ValueError(f"requirement {where} must be a finite number >= 0, got {value}")
        return values

    def requirement_rows(self) -> list[list[float]]:
        """``requirements`` as one list per slot (a single list is one slot's)."""
        return _rows(self.requirements)

    @model_validator(mode="after")
    def _consistent(self) -> MapSpec:
        cells = self.rows * self.cols
        if not 0 <= self.base_cell < cells:
            raise ValueError(
                f"base_cell: {self.base_cell} is outside the {self.rows} x {self.cols} grid (0..{cells - 1})"
            )
        given = [self.requirements is not None, self.requirements_file is not None, self.density_file is not None,
                 self.from_traffic]  # fmt: skip
        if sum(given) != 1:
            raise ValueError(
                "requirements: give one of 'requirements' (a list, or one per slot, or \"traffic\"), "
                "'requirements_file' (a CSV slot,cell,seconds) or 'density_file' (with 'total_seconds')"
            )
        if self.from_traffic and self.traffic is None:
            raise ValueError('requirements: "traffic" needs map.traffic (the vehicles the seconds come from)')
        if self.from_traffic and self.total_seconds is None:
            raise ValueError('total_seconds: required with requirements = "traffic" (equation 1, per slot)')
        if self.traffic == "builtin" and self.image is not None:
            raise ValueError(
                'traffic: "builtin" drives the generated city map\'s streets; a map.image has none known '
                "(give a trajectory file)"
            )
        if self.requirements is not None:
            rows = self.requirement_rows()
            for slot, row in enumerate(rows):
                if len(row) != cells:
                    where = "" if len(rows) == 1 else f"slot {slot} has "
                    raise ValueError(
                        f"requirements: {where}{len(row)} values for a {self.rows} x {self.cols} grid ({cells} cells)"
                    )
            if sum(map(sum, rows)) <= 0:
                raise ValueError("requirements: at least one cell must require sensing")
        elif self.density_file is not None and self.total_seconds is None:
            raise ValueError("total_seconds: required with density_file (equation 1: t(n) = f(n) / sum f * T)")
        ids = [p.id for p in self.pads]
        if len(set(ids)) != len(ids):
            raise ValueError(
                f"pads: pad {next(i for i in ids if ids.count(i) > 1)} is on the map twice (ids 1-8, each once)"
            )
        for pad in self.pads:
            if not (0 <= pad.x_cm <= self.width_cm and 0 <= pad.y_cm <= self.height_cm):
                raise ValueError(f"pads: pad {pad.id} at ({pad.x_cm:g}, {pad.y_cm:g}) is off the "
                                 f"{self.width_cm:g} x {self.height_cm:g} cm map")  # fmt: skip
        return self

    @property
    def cells(self) -> int:
        return self.rows * self.cols


class DroneSpec(_Section):
    """The drone type. Defaults are the DJI Tello EDU of the paper (Table 2: 31.80 W / 31.92 W)."""

    model: str = "tello-edu"
    mass_kg: float = Field(default=0.1, gt=0)
    propeller_diameter_cm: float = Field(default=7.26, gt=0)
    rotors: int = Field(default=4, ge=1)
    battery_mah: float = Field(default=1100.0, gt=0)
    battery_voltage: float = Field(default=3.8, gt=0)
    usable_battery_fraction: float = Field(default=0.8, gt=0, le=1)
    ground_speed_mps: float = Field(default=0.1, gt=0)
    air_speed_mps: float = Field(default=3.0, ge=0)
    efficiency: float = Field(default=0.28464, gt=0, le=1)
    body_area_m2: float = Field(default=0.0599, ge=0)
    drag_coefficient: float = Field(default=1.49, ge=0)
    battery_area_m2: float = Field(default=0.0037, ge=0)
    air_density: float = Field(default=1.225, gt=0)
    gravity: float = Field(default=9.8, gt=0)
    hover_power_w: float | None = Field(default=None, gt=0)
    maneuver_power_w: float | None = Field(default=None, gt=0)

    @property
    def battery_energy_j(self) -> float:
        """Pack energy: capacity x nominal voltage."""
        return self.battery_mah / 1000.0 * 3600.0 * self.battery_voltage

    @property
    def usable_energy_j(self) -> float:
        return self.battery_energy_j * self.usable_battery_fraction


def installed_plugin(value: str, default: str, group: str, what: str) -> str:
    """``value`` if a plug-in of ``group`` has that name (``agents.plugins``), else the error naming
    the installed ones; the default needs no look at the environment's entry points."""
    if value != default:
        from swarmsense.agents.plugins import names

        if value not in names(group):
            raise ValueError(f"{value!r} is not an installed {what} ({', '.join(names(group))})")
    return value


class PlanSpec(_Section):
    count: int = Field(default=16, ge=1, le=4096)
    min_cells: int = Field(default=5, ge=1)
    max_cells: int = Field(default=6, ge=1)
    hover_seconds: float = Field(default=13.0, gt=0)
    seed: int = Field(default=1, ge=0)
    generator: str = Field(default="tours", pattern=r"^[A-Za-z0-9_.\-]+$", min_length=1, max_length=64)
    """How each drone's plans are drawn (``model.generators``; ``swarmsense methods`` lists them)."""

    @field_validator("generator")
    @classmethod
    def _installed(cls, value: str) -> str:
        return installed_plugin(value, "tours", "swarmsense.generators", "plan generator")

    @model_validator(mode="after")
    def _ordered(self) -> PlanSpec:
        if self.max_cells < self.min_cells:
            raise ValueError(f"max_cells: {self.max_cells} is below min_cells {self.min_cells}")
        if self.max_cells > 12:
            raise ValueError(f"max_cells: {self.max_cells} is above 12, the largest exact tour computed here")
        return self


class EposSpec(_Section):
    iterations: int = Field(default=40, ge=1, le=100000)
    children: int = Field(default=2, ge=1, le=MAX_CHILDREN)
    global_cost: str = "RSS"
    scaling: str = "UNIT-LENGTH"
    local_cost: str = "DISC"
    alpha: float = Field(default=0.0, ge=0, le=1)
    beta: float = Field(default=0.0, ge=0, le=1)
    java_compat: bool = False

    @field_validator("global_cost", "scaling", "local_cost")
    @classmethod
    def _known(cls, value: str, info: Any) -> str:
        allowed = {"global_cost": GLOBAL_COSTS, "scaling": SCALINGS, "local_cost": LOCAL_COSTS}[info.field_name]
        if value.upper() not in allowed:
            raise ValueError(f"{value!r} is not one of {', '.join(allowed)}")
        return value.upper()

    @model_validator(mode="after")
    def _weights(self) -> EposSpec:
        if self.alpha + self.beta > 1:
            raise ValueError(f"beta: alpha + beta = {self.alpha + self.beta} exceeds 1")
        return self


class ChoiceSpec(_Section):
    """How the swarm chooses among its plans (``agents.choice``): an installed method's name and
    its own options (``[choice.options]``, checked by the method when it runs)."""

    method: str = Field(default="epos", pattern=r"^[A-Za-z0-9_.\-]+$", min_length=1, max_length=64)
    options: dict[str, float | int | bool | str] = Field(default_factory=dict)

    @field_validator("method")
    @classmethod
    def _installed(cls, value: str) -> str:
        return installed_plugin(value, "epos", "swarmsense.methods", "choice method")


class DronePower(_Section):
    """One drone's own energy figures (``swarmsense calibrate`` fits them to its flights): they
    replace the model's for its plans and its expected energy."""

    hover_w: float = Field(gt=0, le=1000)
    maneuver_w: float = Field(gt=0, le=1000)
    takeoff_landing_j: float = Field(default=0.0, ge=0, le=100000)
    """Energy a trip takes besides its hovers and legs (takeoff, climb and descent, landing)."""
    cell_j: float = Field(default=0.0, ge=0, le=100000)
    """Energy each cell takes besides its hover (the localisation and its correction, the readings)."""


Network = Literal["ap", "station"]
"""A drone's Wi-Fi: its own access point, or joined to a router (see ``DroneEntry.network``)."""


class DroneEntry(_Section):
    id: int = Field(ge=0, le=65535)
    host: str | None = Field(default=None, min_length=1, max_length=253)
    """The drone's address. Left out for an emulated drone: when its fleet starts it gets a free
    loopback address of a block of its own (``drivers.loopback``: two launches on one machine never
    share one), announced in the fleet's addresses file (``emulate --addresses``). A real Tello needs
    one (``fleet scan --write`` fills it in); so does an emulated drone behind ``emulate --netns``."""
    sdk_port: int | None = Field(default=None, ge=0, le=65535)
    """The UDP port the drone takes SDK commands on: a Tello's is 8889 (the default with a host). An
    emulated drone whose host is left out listens on a free one (what 0 asks for anywhere)."""
    pad_cm: tuple[float, float] | None = None
    """Where the drone takes off and lands, in the map frame (x along the columns, y along the rows,
    from cell 0's outer corner); default: the base cell's centre. May lie outside the map, inside
    the geofence."""
    serial: str | None = Field(default=None, min_length=1, max_length=32, pattern=r"^[A-Za-z0-9]+$")
    """The drone's serial number (``sn?``; ``fleet scan --write`` fills it in): ``fleet check`` and
    the preflight refuse a drone that answers with another one (the wrong drone at this address)."""
    network: Network = "ap"
    """How the drone is on Wi-Fi: ``"ap"``, its own access point (one computer per drone, video
    available), or ``"station"``, joined to a router by ``fleet station``: then it sends no video
    (DJI's Tello FAQ, Q8 of dji-sdk/Tello-Python's ``TelloPython_FAQ.txt``: video in station mode
    is "currently not supported"), and every sensed cell's picture is missing, saying why."""
    airspace: str = Field(default="shared", min_length=1, max_length=64)
    """The room the drone flies in: deconfliction keeps apart the drones of one airspace only
    (the sites of an edge deployment fly in different rooms; a cut between them then does not
    leave a drone waiting for word from a room it cannot meet)."""
    power: DronePower | None = None
    """This drone's calibrated figures; default: the ``[drone]`` model's, with no takeoff/landing energy."""
    command_port: int | None = Field(default=None, ge=0, le=65535)
    """Local UDP port the agent sends commands from: real Tellos 9000 + 3 x the drone's rank in the
    fleet by default (a Tello EDU keeps answering the first port it heard from: a fixed one); emulated
    drones any free port (0). Ports are bound before the drone is told them (``port <state> <video>``)."""
    state_port: int | None = Field(default=None, ge=0, le=65535)
    video_port: int | None = Field(default=None, ge=0, le=65535)

    @field_validator("command_port", "state_port", "video_port")
    @classmethod
    def _not_privileged(cls, port: int | None) -> int | None:
        if port is not None and 0 < port < 1025:
            raise ValueError(f"port {port}: give 0 (any free port) or 1025..65535 (a Tello's `port` refuses less)")
        return port


class EmulatorSpec(_Section):
    """The emulated drones (``fleet.driver = "emulator"``)."""

    battery_start: int = Field(default=100, ge=1, le=100)
    power_deviation: float = Field(default=0.05, ge=-0.5, le=0.5)
    """The emulated drone draws the model's power x (1 + this): measured and planned energy differ."""
    takeoff_height_cm: int = Field(default=80, ge=50, le=200)
    """Where a takeoff ends with the exact profile (the Tello profile draws it per drone: 70-100 cm)."""
    profile: Literal["tello", "exact"] = "tello"
    """How imperfect the emulated drones are: ``"tello"`` (the default) as a Tello EDU (moves off by a
    few per cent, hovers that wander, a 3.9 s takeoff, landings that descend, late video, a few lost
    replies: ``drivers.tello_body.TELLO`` and its sources), ``"exact"`` the ideal drone, for the tests
    and benchmarks that compare with exact figures. The world every run trusts is never more
    forgiving than a Tello."""
    seed: int = Field(default=0, ge=0)
    """Seeds every emulated drone's imperfections (each drone its own stream): a run is repeated by it."""


class StationSpec(_Section):
    """A charging station on the floor: ``[[stations]]``. A drone lands on it after a sortie, charges
    (or has its battery swapped) there, and takes off from it for its next sortie when that slot begins."""

    pad_cm: tuple[float, float]
    """Where it stands, in the map frame (as a drone's ``pad_cm``), inside the geofence."""
    capacity: int = Field(default=1, ge=1, le=16)
    """Drones it charges at once."""
    charge_w: float | None = Field(default=None, gt=0, le=1000)
    """Charging power into the pack (W); default: a Tello battery's full charge in
    ``TELLO_FULL_CHARGE_S``. Charging is modelled as linear (a real pack slows near full)."""
    swap_s: float | None = Field(default=None, gt=0, le=86400)
    """Instead of charging: a full battery swapped in, taking this many drone seconds."""
    mission_pad: int | None = Field(default=None, ge=1, le=8)
    """An EDU mission pad (id 1-8) lying on the station, rocket along the map's +y: a drone landing
    there centres on it first (``mon``, ``go 0 0 z speed m<id>``). Without one it lands where dead
    reckoning puts it, which after the way from the map (no fix over the bare floor) was 15-19 cm
    off in the emulator: off a station of ``STATION_RADIUS_CM`` (15 cm), and then it does not charge."""

    @model_validator(mode="after")
    def _one_model(self) -> StationSpec:
        if self.charge_w is not None and self.swap_s is not None:
            raise ValueError("swap_s: give either charge_w (charging) or swap_s (a battery swap), not both")
        return self


class FleetSpec(_Section):
    driver: Literal["emulator", "tello", "none"] = "emulator"
    drones: list[DroneEntry] = Field(min_length=1)
    emulator: EmulatorSpec = EmulatorSpec()

    @field_validator("drones")
    @classmethod
    def _distinct(cls, drones: list[DroneEntry]) -> list[DroneEntry]:
        seen: set[int] = set()
        serials: dict[str, int] = {}
        for drone in drones:
            if drone.id in seen:
                raise ValueError(f"drone id {drone.id} appears twice")
            seen.add(drone.id)
            if drone.serial is not None:
                if drone.serial in serials:
                    raise ValueError(f"serial {drone.serial} is drone {serials[drone.serial]}'s and drone {drone.id}'s")
                serials[drone.serial] = drone.id
        return drones

    @model_validator(mode="after")
    def _own_addresses(self) -> FleetSpec:
        """Emulated drones on this machine each answer on a loopback address of their own: two on one
        would be one emulator answering for both (leave the hosts out and each gets its own). Elsewhere
        an address may be shared: real Tellos on their own access points are all 192.168.10.1, each
        seen from its own computer, and so are the emulated ones of the three-host demo, each in its
        namespace. A real Tello must be named: nothing can find it an address."""
        hosts: dict[str, int] = {}
        for drone in self.drones:
            if drone.host is None:
                if self.driver == "tello":
                    raise ValueError(f"drones: drone {drone.id} has no host: a real Tello needs its address")
                continue
            if self.driver == "emulator" and drone.host in hosts and drone.host.startswith("127."):
                raise ValueError(
                    f"drones: drones {hosts[drone.host]} and {drone.id} share host {drone.host}: each emulated "
                    "drone needs an address of its own (leave the hosts out: each then gets a free one)"
                )
            hosts[drone.host] = drone.id
        return self

    @property
    def ids(self) -> list[int]:
        return sorted(d.id for d in self.drones)

    def find(self, drone: int | None) -> DroneEntry | None:
        """Drone ``drone``'s table, or None when the fleet has no such drone."""
        return next((d for d in self.drones if d.id == drone), None)

    def entry(self, drone: int) -> DroneEntry:
        return next(d for d in self.drones if d.id == drone)

    def ports(self, drone: int) -> tuple[int, int, int]:
        """(command, state, video) UDP ports of the agent driving ``drone``: real Tellos' fixed per drone
        (9000 + 3 x its rank), emulated drones' any free port (0), unless the mission names them."""
        entry = self.entry(drone)
        base = 9000 + 3 * self.ids.index(drone) if self.driver == "tello" else None
        defaults = (0, 0, 0) if base is None else (base, base + 1, base + 2)
        given = (entry.command_port, entry.state_port, entry.video_port)
        return tuple(d if g is None else g for g, d in zip(given, defaults, strict=True))  # type: ignore[return-value]

    def address(self, drone: int) -> tuple[str, int]:
        """Where ``drone`` takes its SDK commands: (host, port). ``MissionError``-worthy ``ValueError``
        when its host was left out and no addresses file gave it one (``model.addresses``)."""
        entry = self.entry(drone)
        if entry.host is None:
            raise ValueError(
                f"fleet.drones: drone {drone} has no host: an emulated drone gets its address when its fleet "
                "starts (`swarmsense emulate MISSION --addresses FILE`; then `agent ... --addresses FILE`)"
            )
        return entry.host, SDK_PORT if entry.sdk_port is None else entry.sdk_port


class ExecutionSpec(_Section):
    """How the selected plans are flown."""

    max_airborne: int = Field(default=1, ge=1)
    """Drones in the air at once: 1 = one trip at a time in agent order (the paper's small map)."""
    telemetry_hz: float = Field(default=4.0, ge=1.0, le=20.0)
    keepalive_s: float = Field(default=5.0, gt=0)
    """Drone seconds without a command after which the driver sends ``keepalive`` while airborne
    (a Tello lands after 15 s without one); at most ``LONGEST_SILENCE_S`` (10 s)."""
    capture_frames: bool | None = None
    """Save the downward camera's frame of each sensed cell (default: on for real and emulated Tellos)."""
    frame_settle_s: float = Field(default=0.5, ge=0, le=5)
    """Drone seconds after a move's reply before the drone counts as settled (it may still sway)."""
    video_latency_s: float = Field(default=0.8, ge=0, le=5)
    """Drone seconds a frame's picture is older than its arrival: only a frame arriving this long
    after the drone settled shows it settled. A Tello's video is 0.3-0.8 s late (DJITelloPy #77,
    #87, #166); the default is the top of that range."""
    frame_wait_s: float = Field(default=1.0, gt=0, le=10)
    """Drone seconds (and at least 0.05 real s) to wait after a cell's hover for a frame that has not
    come yet; then the cell's picture is missing ("no frame") and the flight goes on."""
    wait_timeout_s: float = Field(default=3600.0, gt=0)
    """Longest wait (virtual seconds) for the drones ahead in the trip order."""
    battery_reserve_percent: float = Field(default=15.0, ge=0, le=90)
    """Battery failsafe: at or below this a drone flies home and lands; preflight wants plan + this."""
    geofence_margin_cm: float = Field(default=30.0, ge=0)
    """No move may end farther than this outside the map."""
    energy_drift_percent: float = Field(default=30.0, gt=0)
    """Measured energy this much above the plan so far (and 1 % of the pack) asks the swarm to re-plan.
    A trip that only takes longer than planned is expected to use the model's power for that time:
    it is drift only beyond that as well (the power drifted, not the time)."""
    localise: bool = True
    """Before sensing a cell, register a downward frame against the map's picture and fly back to the
    cell when off by more than ``localise_tolerance_cm`` (``flight.localise``); with video only."""
    localise_tolerance_cm: float = Field(default=2.0, ge=0.5, le=20)
    """Off by more than this (cm) from the cell's centre, the drone corrects before it senses."""
    move_error_percent: float = Field(default=5.0, ge=0, le=50)
    """How far a ``go`` may end from where it was told, as a share of its length: a Tello's is about
    +-5 % (a DJITelloPy maintainer, issue #200). The deconfliction widens each drone's clearance
    by what it may have erred since its last fix."""
    hover_drift_cm_s: float = Field(default=0.5, ge=0, le=20)
    """How fast a hovering drone may wander (cm/s): assumed (no source for a Tello over a textured
    floor; the emulator's Tello profile draws 0.3 cm/s sd per axis). Widens the clearance likewise."""
    replan: bool = True
    """When a member is lost mid-round, the survivors start a new round among themselves."""
    max_rounds: int = Field(default=5, ge=0, le=100)
    """Re-planning rounds at most (after the first)."""
    separation_cm: float = Field(default=25.0, gt=0)
    """Two airborne drones closer than this horizontally (and ``separation_vertical_cm`` vertically) conflict."""
    separation_vertical_cm: float = Field(default=60.0, gt=0)
    """The downwash: a drone this far below another one is still in its way."""
    deconflict: bool = True
    """With several drones in the air, the agents keep them apart (``flight.deconflict``): each
    leg waits until the space it needs is clear. Off only to show what happens without it."""
    clearance_margin_cm: float = Field(default=3.0, ge=0)
    """Deconfliction keeps drones ``separation_cm`` + this apart: room for rounding and a late
    position. A real Tello drifts more: raise ``separation_cm`` for real flights. (On the paper's
    map, cells are 29.5 cm apart in rows: a clearance above that keeps neighbouring cells apart.)"""

    @property
    def clearance_cm(self) -> float:
        return self.separation_cm + self.clearance_margin_cm

    @field_validator("keepalive_s")
    @classmethod
    def _below_autoland(cls, value: float) -> float:
        if value > LONGEST_SILENCE_S:
            raise ValueError(
                f"{value:g} s leaves {AUTOLAND_S - value:g} s below the Tello's {AUTOLAND_S:g} s auto-land; at most "
                f"{LONGEST_SILENCE_S:g} s (a {SILENCE_MARGIN_S:g} s margin for a lost reply and a busy host)"
            )
        return value


PAD_SPACING = 1.2
"""Default pads are this many separations apart: room for a real Tello's drift at takeoff."""


def _ring(width: float, height: float, offset: float, spacing: float) -> list[tuple[float, float]]:
    """Points every ``spacing`` cm on the rectangle ``offset`` cm outside the map, from cell 0's
    corner along the base edge (y = -offset), up the far side, back along the top, down the near side."""
    low_x, low_y, high_x, high_y = -offset, -offset, width + offset, height + offset
    corners = [(low_x, low_y), (high_x, low_y), (high_x, high_y), (low_x, high_y)]
    points: list[tuple[float, float]] = []
    carry = 0.0
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1], strict=True):
        length = math.dist((x0, y0), (x1, y1))
        at = carry
        while at < length - 1e-9:
            points.append((round(x0 + (x1 - x0) * at / length, 1), round(y0 + (y1 - y0) * at / length, 1)))
            at += spacing
        carry = at - length
    return points


def pad_points(width: float, height: float, margin: float, spacing: float) -> list[tuple[float, float]]:
    """Where default pads may go: rings ``spacing`` apart from half the geofence ``margin`` out to
    the fence, points ``spacing`` apart on each, and none closer than that to an earlier one."""
    offsets = [margin / 2 + k * spacing for k in range(int((margin / 2) // spacing) + 1)]
    points: list[tuple[float, float]] = []
    for point in (p for offset in offsets for p in _ring(width, height, offset, spacing)):
        if all(math.dist(point, other) >= spacing for other in points):
            points.append(point)
    return points


class Mission(_Section):
    mission: MissionInfo
    map: MapSpec
    drone: DroneSpec = DroneSpec()
    plans: PlanSpec = PlanSpec()
    epos: EposSpec = EposSpec()
    choice: ChoiceSpec = ChoiceSpec()
    fleet: FleetSpec
    execution: ExecutionSpec = ExecutionSpec()
    stations: list[StationSpec] = Field(default_factory=list)
    source_dir: str = Field(default=".", exclude=True)
    pads_laid_out: list[int] = Field(default_factory=list, exclude=True)
    """The drones whose pads were laid out by default (say so to the user)."""

    @model_validator(mode="after")
    def _feasible(self) -> Mission:
        self._slots_consistent()
        if self.map.requirements is not None:
            wanted = max(sum(1 for r in row if r > 0) for row in self.map.requirement_rows())
            if self.plans.min_cells > wanted:
                raise ValueError(
                    f"plans.min_cells: {self.plans.min_cells} cells per plan, but only {wanted} cells require sensing"
                )
        if self.fleet.driver != "none":
            cell_w, cell_h = self.map.width_cm / self.map.cols, self.map.height_cm / self.map.rows
            if min(cell_w, cell_h) <= 20:
                raise ValueError(
                    f"map.cols: cells of {cell_w:.1f} x {cell_h:.1f} cm are too small to fly: a Tello 'go' must "
                    "move more than 20 cm along some axis, so each cell side must exceed 20 cm "
                    '(or set fleet.driver = "none")'
                )
        self._lay_out_pads()
        self._stations_apart()
        for entry in self.fleet.drones:
            if entry.pad_cm is not None and (outside := self._outside_fence(entry.pad_cm)):
                raise ValueError(f"fleet.drones: drone {entry.id}'s pad {outside}")
        power = power_model(self.drone)
        smallest = power.hover_w * self.plans.hover_seconds * self.plans.min_cells
        if smallest > self.drone.usable_energy_j:
            raise ValueError(
                f"drone.battery_mah: {self.drone.usable_energy_j:.0f} J usable cannot cover even the smallest plan "
                f"({self.plans.min_cells} cells x {self.plans.hover_seconds:g} s hovering = {smallest:.0f} J)"
            )
        return self

    def _slots_consistent(self) -> None:
        """Slots, their requirements and the stations agree (each message names its field)."""
        slots, info = self.mission.slot_count, self.mission
        if slots > 1 and info.slot_s is None:
            raise ValueError(f"mission.slot_s: a mission of {slots} slots needs the drone seconds of each slot")
        given = self.map.requirements
        nested = bool(given) and isinstance(given[0], list)  # type: ignore[index]
        if given is not None and slots == 1 and nested and len(given) != 1:
            raise ValueError(f"map.requirements: {len(given)} lists (one per slot) but mission.slots is not set")
        if given is not None and slots > 1 and (not nested or len(given) != slots):
            count = f"{len(given)} lists" if nested else "one list of cells"
            raise ValueError(f"map.requirements: {count} for {slots} slots: give one list per slot")
        if self.map.requirements_file is not None and slots == 1:
            raise ValueError("map.requirements_file: a CSV of slot,cell,seconds needs mission.slots")
        if self.stations and slots == 1:
            raise ValueError("stations: a mission of one slot has no time to charge in (set mission.slots)")
        for index, station in enumerate(self.stations):
            if outside := self._outside_fence(station.pad_cm):
                raise ValueError(f"stations[{index}].pad_cm: {outside}")

    def _outside_fence(self, point: tuple[float, float]) -> str:
        """What is wrong with a point on the floor (a pad, a station): "" inside the geofence."""
        margin, width, height = self.execution.geofence_margin_cm, self.map.width_cm, self.map.height_cm
        x, y = point
        if -margin <= x <= width + margin and -margin <= y <= height + margin:
            return ""
        return f"({x:g}, {y:g}) cm is outside the geofence (the map {width:g} x {height:g} cm plus {margin:g} cm)"

    def _stations_apart(self) -> None:
        """Stations keep the separation from each other and from the drones' own pads."""
        separation = self.execution.separation_cm
        pads = [(f"drone {e.id}'s pad", e.pad_cm) for e in self.fleet.drones if e.pad_cm is not None]
        if self.stations and any(e.pad_cm is None for e in self.fleet.drones):  # (they start from the base cell)
            cell_w, cell_h = self.map.width_cm / self.map.cols, self.map.height_cm / self.map.rows
            row, col = divmod(self.map.base_cell, self.map.cols)
            pads.append(("the base cell's centre", ((col + 0.5) * cell_w, (row + 0.5) * cell_h)))
        taken = {p.id: "the map" for p in self.map.pads}
        for index, station in enumerate(self.stations):
            if station.mission_pad is not None and station.mission_pad in taken:
                raise ValueError(f"stations[{index}].mission_pad: pad {station.mission_pad} is on "
                                 f"{taken[station.mission_pad]} already (each pad id once)")  # fmt: skip
            if station.mission_pad is not None:
                taken[station.mission_pad] = f"station {index}"
            for name, point in pads + [(f"station {k}", s.pad_cm) for k, s in enumerate(self.stations[:index])]:
                if math.dist(station.pad_cm, point) < separation:
                    raise ValueError(
                        f"stations[{index}].pad_cm: {math.dist(station.pad_cm, point):.1f} cm from {name}, closer "
                        f"than execution.separation_cm ({separation:g} cm)"
                    )

    def slot_requirements(self) -> list[list[float]]:
        """Hover seconds required per slot and cell: one list per slot (one slot: ``requirements()``)."""
        slots = self.mission.slot_count
        if self.map.requirements_file is not None:
            path = Path(self.source_dir) / self.map.requirements_file
            return [list(row) for row in _slot_csv_cached(path, slots, self.map.cells, _stamp(path))]
        if self.map.from_traffic:
            return self._traffic_seconds()
        if self.map.requirements is not None:
            return self.map.requirement_rows()
        return [self._density_seconds()] * slots  # (a density grid: the same seconds in every slot)

    def traffic_source(self) -> TrafficSource | None:
        """What the map's vehicles are made from (None: a map without ``traffic``)."""
        from swarmsense.mission.model.traffic import HORIZON_S, TrafficSource

        spec, slots = self.map, self.mission
        if spec.traffic is None:
            return None
        where = "builtin" if spec.traffic == "builtin" else str(Path(self.source_dir) / spec.traffic)
        horizon = slots.slot_count * slots.slot_s if slots.slot_s else HORIZON_S
        return TrafficSource(where, spec.traffic_seed, spec.width_cm, spec.height_cm, spec.vehicle_cm, horizon)

    def vehicles(self) -> Vehicles | None:
        """The map's vehicles (``mission.model.traffic``), made once; a bad trajectory file is a ``MissionError``."""
        from swarmsense.mission.model.traffic import load_traffic
        from swarmsense.mission.model.traffic_files import TrajectoryError

        source = self.traffic_source()
        if source is None:
            return None
        try:
            return load_traffic(source)
        except TrajectoryError as exc:
            raise MissionError(f"map.traffic: {exc}") from None

    def vehicle_size(self) -> tuple[float, float]:
        """A vehicle's (length, width) on the map, cm (``map.vehicle_cm`` or the default car)."""
        from swarmsense.mission.model.traffic import vehicle_size

        return vehicle_size(self.map.width_cm, self.map.height_cm, self.map.vehicle_cm)

    def _traffic_seconds(self) -> list[list[float]]:
        from swarmsense.mission.model.traffic import slot_windows, traffic_requirements

        vehicles = self.vehicles()
        assert vehicles is not None and self.map.total_seconds is not None
        windows = slot_windows(self.mission.slot_count, self.mission.slot_s, vehicles)
        shape = (self.map.rows, self.map.cols, self.map.width_cm, self.map.height_cm)
        try:
            return traffic_requirements(vehicles, windows, shape, self.map.total_seconds)
        except ValueError as exc:
            raise MissionError(f'map.requirements: "traffic": {exc}') from None

    def power_of(self, drone: int | None) -> PowerModel:
        """Drone ``drone``'s power figures: its calibrated ``power`` where it has one, else the model's."""
        model = power_model(self.drone)
        entry = self.fleet.find(drone)
        if entry is None or entry.power is None:
            return model
        own = entry.power
        return PowerModel(own.hover_w, own.maneuver_w, model.ground_speed_mps, own.takeoff_landing_j, own.cell_j)

    def requirements(self) -> list[float]:
        """Hover seconds required per cell: the list, or equation (1) over the density grid; over
        slots, every slot's one after the other (slot-major: the vector a plan over time is chosen against)."""
        if self.mission.slot_count > 1:
            return [need for row in self.slot_requirements() for need in row]
        if self.map.requirements is not None:
            return self.map.requirement_rows()[0]
        if self.map.from_traffic:
            return self.slot_requirements()[0]
        return self._density_seconds()

    def _density_seconds(self) -> list[float]:
        path = Path(self.source_dir) / str(self.map.density_file)
        density = _density_grid(path, self.map.rows, self.map.cols, _stamp(path))
        total = sum(density)
        assert self.map.total_seconds is not None
        return [f / total * self.map.total_seconds for f in density]

    def map_summary(self, slot: int | None = None) -> dict[str, Any]:
        """The map's shape, size and requirements, in every telemetry sample (``watch`` needs nothing
        else). A mission over slots: the requirements of ``slot`` (the first while none is flown
        yet), and which slot of how many: the live views show the slot being flown."""
        summary = {"rows": self.map.rows, "cols": self.map.cols, "required": self.requirements(),
                   "width_cm": self.map.width_cm, "height_cm": self.map.height_cm,
                   "reserve_percent": self.execution.battery_reserve_percent}  # fmt: skip
        if self.mission.slot_count > 1:
            now = slot or 0
            summary.update(required=self.slot_requirements()[now], slot=now, slots=self.mission.slot_count)
        return summary

    def _lay_out_pads(self) -> None:
        """Pads apart by the separation; with several drones in the air, one per drone by default.

        Where ``max_airborne > 1`` and a drone has no ``pad_cm``, its pad is laid out on a ring
        just outside the map (half the geofence margin out, inside the fence), starting at cell
        0's corner and going along the base edge, spaced by ``PAD_SPACING`` x the separation, in
        drone id order; a full ring goes on to the next one, that spacing farther out, while it is
        inside the fence (a large fleet needs a wide margin: ``scaled.scaled_mission`` sets one);
        explicit pads are kept and the layout keeps clear of them. With one
        drone in the air at a time the pads stay at the base cell (the paper's single pad).
        """
        separation = self.execution.separation_cm
        given = [(e.id, e.pad_cm) for e in self.fleet.drones if e.pad_cm is not None]
        room = {e.id: e.airspace for e in self.fleet.drones}
        for (a, pa), (b, pb) in itertools.combinations(given, 2):
            if room[a] == room[b] and math.dist(pa, pb) < separation:
                raise ValueError(
                    f"fleet.drones: the pads of drones {a} and {b} are {math.dist(pa, pb):.1f} cm apart, closer "
                    f"than execution.separation_cm ({separation:g} cm)"
                )
        missing = sorted(e.id for e in self.fleet.drones if e.pad_cm is None)
        if self.execution.max_airborne <= 1 or not missing:
            return
        spacing = PAD_SPACING * separation
        taken = [p for _, p in given]
        laid: dict[int, tuple[float, float]] = {}
        points = pad_points(self.map.width_cm, self.map.height_cm, self.execution.geofence_margin_cm, spacing)
        for point in points:
            if len(laid) == len(missing):
                break
            if all(math.dist(point, other) >= spacing for other in taken):
                laid[missing[len(laid)]] = point
                taken.append(point)
        if len(laid) < len(missing):
            raise ValueError(
                f"fleet.drones: no room for {len(missing)} default pads {spacing:g} cm apart around the map; "
                "give each drone its pad_cm"
            )
        for entry in self.fleet.drones:
            if entry.id in laid:
                entry.pad_cm = laid[entry.id]
        self.pads_laid_out = sorted(laid)

    def effective_toml(self) -> str:
        """The mission as used (defaults filled in, density resolved), for the run folder."""
        data = self.model_dump(mode="json", exclude_none=True)
        data["map"].pop("density_file", None)
        data["map"].pop("total_seconds", None)
        data["map"].pop("requirements_file", None)
        if not data.get("stations"):
            data.pop("stations", None)  # (a mission file without stations reads as it always did)
        slots = self.mission.slot_count
        data["map"]["requirements"] = self.slot_requirements() if slots > 1 else self.requirements()
        if self.map.traffic not in (None, "builtin"):  # (the run folder's copy is traffic.csv; this reads anywhere)
            data["map"]["traffic"] = str((Path(self.source_dir) / str(self.map.traffic)).resolve())
        return dump_toml(data)


@functools.lru_cache(maxsize=8)
def _density_grid(path: Path, rows: int, cols: int, stamp: tuple[int, int]) -> tuple[float, ...]:
    """``read_density_grid``, once per file as it is on disk (``stamp``: its size and mtime): every
    telemetry sample carries the requirements, four times a second per drone."""
    return tuple(read_density_grid(path, rows, cols))


def _stamp(path: Path) -> tuple[int, int]:
    """A file's (size, mtime_ns), or (-1, -1) when it cannot be read (the reader then says why)."""
    try:
        stat = path.stat()
    except OSError:
        return (-1, -1)
    return (stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=8)
def _slot_csv_cached(path: Path, slots: int, cells: int, stamp: tuple[int, int]) -> tuple[tuple[float, ...], ...]:
    """``_slot_csv`` once per file as it is on disk (a plan's draws ask for the requirements often)."""
    return tuple(tuple(row) for row in _slot_csv(path, slots, cells))


def _slot_csv(path: Path, slots: int, cells: int) -> list[list[float]]:
    """``map.requirements_file``: rows ``slot,cell,seconds`` after a header; what is not listed needs 0."""
    where = f"map.requirements_file: {path}"
    if not path.is_file():
        raise MissionError(f"{where} does not exist")
    with open(path, encoding="utf-8", newline="") as handle:
        lines = [row for row in csv.reader(handle) if row and not row[0].lstrip().startswith("#")]
    if not lines or [c.strip() for c in lines[0]] != ["slot", "cell", "seconds"]:
        raise MissionError(f"{where}: the first line must be the header slot,cell,seconds")
    needs = [[0.0] * cells for _ in range(slots)]
    seen: set[tuple[int, int]] = set()
    for number, row in enumerate(lines[1:], start=2):
        if len(row) != 3:
            raise MissionError(f"{where} line {number}: {len(row)} values, expected slot,cell,seconds")
        try:
            slot, cell, seconds = int(row[0]), int(row[1]), float(row[2])
        except ValueError:
            raise MissionError(f"{where} line {number}: {','.join(row)!r} is not slot,cell,seconds") from None
        if not (0 <= slot < slots and 0 <= cell < cells):
            raise MissionError(
                f"{where} line {number}: slot {slot}, cell {cell} is outside slots 0..{slots - 1}, cells 0..{cells - 1}"
            )
        if not math.isfinite(seconds) or seconds < 0:
            raise MissionError(f"{where} line {number}: seconds must be a finite number >= 0, got {seconds}")
        if (slot, cell) in seen:
            raise MissionError(f"{where} line {number}: slot {slot}, cell {cell} is listed twice")
        seen.add((slot, cell))
        needs[slot][cell] = seconds
    if sum(map(sum, needs)) <= 0:
        raise MissionError(f"{where}: no cell requires sensing")
    return needs


def read_density_grid(path: Path, rows: int, cols: int) -> list[float]:
    """A ``rows`` x ``cols`` CSV of kernel-density values f(n), row 0 first."""
    if not path.is_file():
        raise MissionError(f"map.density_file: {path} does not exist")
    values: list[float] = []
    with open(path, encoding="utf-8", newline="") as handle:
        lines = [row for row in csv.reader(handle) if row and not row[0].lstrip().startswith("#")]
    if len(lines) != rows:
        raise MissionError(f"map.density_file: {path} has {len(lines)} rows, the map has {rows}")
    for number, row in enumerate(lines, start=1):
        if len(row) != cols:
            raise MissionError(
                f"map.density_file: {path} row {number} has {len(row)} values, the map has {cols} columns"
            )
        for text in row:
            try:
                value = float(text)
            except ValueError:
                raise MissionError(f"map.density_file: {path} row {number}: {text.strip()!r} is not a number") from None
            if not math.isfinite(value) or value < 0:
                raise MissionError(f"map.density_file: {path} row {number}: density must be >= 0, got {value}")
            values.append(value)
    if sum(values) <= 0:
        raise MissionError(f"map.density_file: {path} has no positive density")
    return values


def _field_path(location: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for part in location:
        if isinstance(part, int):
            parts.append(f"[{part}]")
        else:
            parts.append(("." if parts else "") + str(part))
    return "".join(parts) or "mission"


_FIELD_MARKS = str.maketrans("", "", "._[]")
"""What a field path holds besides letters and digits (``stations[0].pad_cm``)."""


def describe_error(error: dict[str, Any]) -> str:
    message = str(error.get("msg", "invalid"))
    for prefix in ("Value error, ", "Assertion failed, "):
        if message.startswith(prefix):
            message = message[len(prefix) :]
    where = _field_path(tuple(error.get("loc", ())))
    # Model-level validators put the field name in front of their message themselves.
    head, sep, rest = message.partition(": ")
    if sep and " " not in head and head.translate(_FIELD_MARKS).isalnum():
        where = f"{where}.{head}" if where != "mission" and not head.startswith(where) else head
        message = rest
    if error.get("type") == "missing":
        message = "is missing"
    elif error.get("type") == "extra_forbidden":
        message = "is not a known field"
    return f"{where}: {message}"


def parse_mission(data: dict[str, Any], source: str = "<mission>", source_dir: str = ".") -> Mission:
    try:
        mission = Mission.model_validate({**data, "source_dir": source_dir})
    except ValidationError as exc:
        first = exc.errors()[0]
        more = len(exc.errors()) - 1
        suffix = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        raise MissionError(f"{source}: {describe_error(dict(first))}{suffix}") from None
    if mission.map.traffic is not None:
        try:  # (a trajectory file's mistakes are the mission's: named now, not at the first frame)
            mission.vehicles()
        except MissionError as exc:
            raise MissionError(f"{source}: {exc}") from None
    if mission.map.density_file is not None or mission.map.requirements_file is not None or mission.map.from_traffic:
        try:
            mission.requirements()
        except MissionError as exc:
            raise MissionError(f"{source}: {exc}") from None
    return mission


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; raises ``MissionError`` with a one-line message."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionError(f"{path}: cannot read the mission file ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{path}: not valid TOML: {exc}") from None
    return parse_mission(data, str(path), str(path.parent))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):  # a nested table, written inline
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items() if v is not None) + " }"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def dump_toml(data: dict[str, Any]) -> str:
    """A small TOML writer for the mission's shape: tables, arrays of tables, scalars, lists."""
    lines: list[str] = []
    for section, body in data.items():
        if isinstance(body, dict):
            lines.append(f"[{section}]")
            nested = []
            for key, value in body.items():
                if isinstance(value, list) and value and isinstance(value[0], dict):
                    nested.append((key, value))
                elif value is not None:
                    lines.append(f"{key} = {_toml_value(value)}")
            for key, items in nested:
                for item in items:
                    lines.append("")
                    lines.append(f"[[{section}.{key}]]")
                    lines.extend(f"{k} = {_toml_value(v)}" for k, v in item.items() if v is not None)
            lines.append("")
        elif body is not None:
            lines.insert(0, f"{section} = {_toml_value(body)}")
    return "\n".join(lines).rstrip() + "\n"
