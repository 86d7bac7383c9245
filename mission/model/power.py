"""The drone power model after Stolaroff et al. (2018), as the paper uses it.

* body and battery drag at the air speed: ``D = rho v_a^2 (A_body C_d + A_batt) / 2``,
  pitch ``theta = atan(D / mg)``, thrust ``T = mg + D``;
* hovering: ``P_h = T^(3/2) / (eta sqrt(0.5 pi d^2 n rho))``;
* manoeuvring at ground speed v: induced velocity ``v_i``, the positive root of
  ``C^2 x^4 + 2 C^2 v sin(theta) x^3 + (C v)^2 x^2 - 4 T^2 = 0`` with ``C = pi d^2 n rho``,
  and ``P_f = (v sin(theta) + v_i) T / eta``.

With the Tello EDU defaults (air speed 3.0 m/s, eta 0.28464) this gives the paper's
Table 2: 31.80 W hovering and 31.92 W manoeuvring. Fixed powers in the mission override it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class DroneFigures(Protocol):
    """The drone's numbers the model needs (the mission file's ``[drone]`` table has them).

    A protocol, not the mission file's class: the power model depends on numbers, and the
    mission file, which checks plans against it, depends on the power model.
    """

    mass_kg: float
    propeller_diameter_cm: float
    rotors: int
    ground_speed_mps: float
    air_speed_mps: float
    efficiency: float
    body_area_m2: float
    drag_coefficient: float
    battery_area_m2: float
    air_density: float
    gravity: float
    hover_power_w: float | None
    maneuver_power_w: float | None


@dataclass(frozen=True)
class PowerModel:
    hover_w: float
    maneuver_w: float
    ground_speed_mps: float
    takeoff_landing_j: float = 0.0
    """A trip's energy besides hovers and legs (takeoff, climb/descent, landing): 0 in the model,
    fitted per drone by ``swarmsense calibrate``."""
    cell_j: float = 0.0
    """Each cell's energy besides its hover (the localisation, its correction, the readings): 0 in
    the model, fitted per drone by ``swarmsense calibrate``."""

    def energy_j(self, distance_m: float, hover_s: float, cells: int = 0) -> float:
        """Planned energy of a route: ``P_f * L / v + P_h * t_hover`` (+ the takeoff and landing and
        each of its ``cells``' overhead, if calibrated)."""
        legs_and_hovers = self.maneuver_w * distance_m / self.ground_speed_mps + self.hover_w * hover_s
        return legs_and_hovers + self.takeoff_landing_j + self.cell_j * cells


def induced_velocity(thrust: float, speed: float, pitch: float, c: float) -> float:
    """The positive real root of the induced-velocity quartic."""
    coefficients = [c * c, 2 * c * c * speed * math.sin(pitch), (c * speed) ** 2, 0.0, -4 * thrust * thrust]
    roots = np.roots(coefficients)
    positive = [r.real for r in roots if abs(r.imag) < 1e-9 * max(1.0, abs(r.real)) and r.real > 0]
    if not positive:
        raise ValueError("the induced-velocity equation has no positive root")
    return float(max(positive))


def power_model(drone: DroneFigures) -> PowerModel:
    """Hover and manoeuvring power of ``drone`` (fixed values in the mission take precedence)."""
    d = drone.propeller_diameter_cm / 100.0
    rho = drone.air_density
    weight = drone.mass_kg * drone.gravity
    drag = rho * drone.air_speed_mps**2 * (drone.body_area_m2 * drone.drag_coefficient + drone.battery_area_m2) / 2
    pitch = math.atan(drag / weight)
    thrust = weight + drag
    hover = thrust**1.5 / (drone.efficiency * math.sqrt(0.5 * math.pi * d * d * drone.rotors * rho))
    c = math.pi * d * d * drone.rotors * rho
    v = drone.ground_speed_mps
    maneuver = (v * math.sin(pitch) + induced_velocity(thrust, v, pitch, c)) * thrust / drone.efficiency
    return PowerModel(
        hover_w=drone.hover_power_w if drone.hover_power_w is not None else hover,
        maneuver_w=drone.maneuver_power_w if drone.maneuver_power_w is not None else maneuver,
        ground_speed_mps=v,
    )
