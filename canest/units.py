"""Units canest understands at its edges, and the roles it knows.

Inside canest every quantity is SI (m, s, rad, N, N·m, Pa, kg). A config maps a *role* (what
the estimators need, e.g. ``wheel_speed_fl``) to a DBC signal and says which unit the DBC value is
in; :func:`converter` turns that into an SI conversion ``si = raw * factor`` (plus the linear
wheel-speed case, which divides by the wheel radius).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

G0 = 9.80665  # standard gravity, m/s^2

# dimension -> {unit spelling: factor to SI}
UNITS: dict[str, dict[str, float]] = {
    "angular_velocity": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rpm": 2.0 * math.pi / 60.0,
                         "1/min": 2.0 * math.pi / 60.0, "rev/min": 2.0 * math.pi / 60.0,
                         "rad/sec": 1.0, "deg/sec": math.pi / 180.0, "°/s": math.pi / 180.0,
                         "dps": math.pi / 180.0, "U/min": 2.0 * math.pi / 60.0},
    "velocity": {"m/s": 1.0, "km/h": 1.0 / 3.6, "kph": 1.0 / 3.6, "kmh": 1.0 / 3.6,
                 "mph": 0.44704, "kn": 0.514444, "knots": 0.514444, "km/hr": 1.0 / 3.6,
                 "m/sec": 1.0},
    "acceleration": {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "m/s/s": 1.0, "m/sec^2": 1.0,
                     "g": G0, "mg": G0 * 1e-3},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0, "°": math.pi / 180.0, "degree": math.pi / 180.0,
              "degrees": math.pi / 180.0},
    "torque": {"Nm": 1.0, "N.m": 1.0, "N·m": 1.0, "N m": 1.0, "N*m": 1.0, "N-m": 1.0, "kNm": 1000.0},
    "pressure": {"Pa": 1.0, "hPa": 1e2, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "mbar": 1e2,
                 "psi": 6894.757293168},
    "latlon": {"deg": 1.0, "°": 1.0},
    "length": {"m": 1.0, "km": 1000.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048},
    "fraction": {"": 1.0, "1": 1.0, "%": 0.01},
    "bool": {"": 1.0, "1": 1.0},
    "enum": {"": 1.0, "1": 1.0},
}


@dataclass(frozen=True)
class Role:
    name: str
    dimension: str
    doc: str
    si_unit: str


def _roles() -> dict[str, Role]:
    r: dict[str, Role] = {}

    def add(name: str, dim: str, si: str, doc: str) -> None:
        r[name] = Role(name, dim, doc, si)

    for w in ("fl", "fr", "rl", "rr"):
        add(f"wheel_speed_{w}", "angular_velocity", "rad/s",
            "wheel angular speed; a linear unit converts through vehicle.wheel_radius_m")
        add(f"brake_pressure_{w}", "pressure", "Pa", "brake line pressure at the wheel")
    add("brake_pressure", "pressure", "Pa", "master cylinder pressure (used for every wheel)")
    for a in ("x", "y", "z"):
        add(f"accel_{a}", "acceleration", "m/s^2", f"accelerometer {a}, vehicle frame")
    for rate in ("yaw_rate", "roll_rate", "pitch_rate"):
        add(rate, "angular_velocity", "rad/s", rate.replace("_", " "))
    add("steering_wheel_angle", "angle", "rad", "steering wheel angle, left positive")
    add("steering_wheel_rate", "angular_velocity", "rad/s", "steering wheel angular rate")
    for ax in ("front", "rear"):
        add(f"em_torque_{ax}", "torque", "N.m", f"{ax} electric motor shaft torque estimate")
        add(f"em_speed_{ax}", "angular_velocity", "rad/s", f"{ax} electric motor shaft speed")
    add("ice_torque", "torque", "N.m", "combustion engine torque")
    add("ice_speed", "angular_velocity", "rad/s", "combustion engine speed")
    add("gps_latitude", "latlon", "deg", "WGS84 latitude")
    add("gps_longitude", "latlon", "deg", "WGS84 longitude")
    add("gps_altitude", "length", "m", "GNSS altitude, as the receiver gives it (the MCAP /gps fixes)")
    add("gps_speed", "velocity", "m/s", "GNSS ground speed")
    add("gps_heading", "angle", "rad", "GNSS course over ground")
    add("vehicle_speed", "velocity", "m/s", "vehicle speed as reported by the car")
    add("accel_pedal", "fraction", "1", "accelerator pedal position, 0..1")
    add("brake_pedal", "bool", "1", "brake pedal pressed")
    add("gear", "enum", "1", "selected gear (raw DBC value)")
    add("abs_active", "bool", "1", "ABS intervention active")
    add("esc_active", "bool", "1", "ESC intervention active")
    add("tcs_active", "bool", "1", "traction control intervention active")
    return r


ROLES: dict[str, Role] = _roles()
SEATBELT_PREFIX = "seatbelt_"


def role_dimension(role: str) -> str | None:
    """Dimension of a role, or None when canest does not know it.

    ``seatbelt_<seat>`` roles are booleans; whether the seat exists is checked by the config.
    """
    if role in ROLES:
        return ROLES[role].dimension
    if role.startswith(SEATBELT_PREFIX) and len(role) > len(SEATBELT_PREFIX):
        return "bool"
    return None


def normalize_unit(unit: str) -> str:
    u = unit.strip()
    u = re.sub(r"\s+", " ", u)
    return u


def find_unit(unit: str) -> tuple[str, float] | None:
    """(dimension, factor) of a unit spelling, first exact then case-insensitive; None if unknown."""
    u = normalize_unit(unit)
    for dim, table in UNITS.items():
        if u in table and dim not in ("latlon", "bool", "enum", "fraction"):
            return dim, table[u]
    low = u.lower()
    for dim, table in UNITS.items():
        if dim in ("latlon", "bool", "enum", "fraction"):
            continue
        for k, v in table.items():
            if k.lower() == low:
                return dim, v
    return None


def allowed_units(dimension: str) -> list[str]:
    units = list(UNITS[dimension])
    if dimension == "angular_velocity":
        units += list(UNITS["velocity"])
    return [u for u in units if u]


def si_factor(dimension: str, unit: str) -> tuple[float, bool] | None:
    """Factor turning a value in ``unit`` into the SI unit of ``dimension``.

    Returns ``(factor, needs_wheel_radius)``; the second is True for a linear speed given for an
    angular-velocity role (wheel speed in km/h), which is then divided by the wheel radius.
    None when the unit does not fit the dimension.
    """
    u = normalize_unit(unit)
    table = UNITS[dimension]
    for k, v in table.items():
        if k == u or k.lower() == u.lower():
            return v, False
    if dimension == "angular_velocity":
        for k, v in UNITS["velocity"].items():
            if k == u or k.lower() == u.lower():
                return v, True
    return None
