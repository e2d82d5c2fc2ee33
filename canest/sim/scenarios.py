"""Scenarios as data: a drive is a list of manoeuvres (:mod:`canest.sim.manoeuvres`), on a road, with a load.

A scenario is a sequence of manoeuvres, run in order by :class:`DriverModel` — in Python
(``LIBRARY``, the shipped scenarios) or a TOML file (:func:`load_scenario_file`)::

    name = "my-drive"
    duration_s = 90
    [load]
    occupants = { driver = 80.0, passenger = 65.0 }
    cargo_kg = 40.0
    [[road.segments]]
    start_m = 0.0
    surface = "wet"
    [[drive]]
    kind = "accelerate"
    to_kmh = 60
    [[drive]]
    kind = "excitation"
    hold = "regen"
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .driver import Controllers, Target
from .manoeuvres import (MANOEUVRES, Accelerate, Brake, City, Coast, Context, Corner, Cruise,
                         Excitation, Highway, LaneChange, Standstill)
from .params import LoadCase
from .road import Road, Segment
from .vehicle import Command, Observation

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


# --------------------------------------------------------------------------------------------
@dataclass
class Scenario:
    """A named drive: manoeuvres on a road with a load, and what it is for."""

    name: str
    description: str
    drive: list
    duration_s: float
    road: Road = field(default_factory=Road)
    load: LoadCase = field(default_factory=LoadCase)
    init_speed_kmh: float = 0.0
    wind_east_north_mps: tuple[float, float] = (0.0, 0.0)   # air velocity (where it blows to)
    vehicle: dict = field(default_factory=dict)             # VehicleParams overrides


class DriverModel:
    """Runs a scenario's manoeuvres in order; the kernel calls it every control period."""

    def __init__(self, scenario: Scenario, ctl: Controllers, rng: np.random.Generator, t_end: float):
        self.sc = scenario
        self.ctl = ctl
        self.ctx = Context(ctl, rng, scenario.load, t_end)
        self._queue = list(scenario.drive)
        self._gen = None
        self._cur = None

    def _next(self):
        if self._cur is not None:
            self.ctx.log[-1]["t_end"] = self.ctx.t
        if not self._queue:
            self._gen, self._cur = None, None
            return
        m = self._queue.pop(0)
        self._cur = m
        self._gen = m.run(self.ctx)
        self.ctx.log.append({"kind": m.kind, "t_start": self.ctx.t, "t_end": None,
                             "params": {f.name: getattr(m, f.name) for f in fields(m)}})

    def __call__(self, o: Observation) -> Command:
        ctx = self.ctx
        ctx.obs, ctx.t = o, o.t
        if self._gen is None and self._cur is None and self._queue:
            self._next()
        tgt = None
        while self._gen is not None:
            try:
                tgt = next(self._gen)
                break
            except StopIteration:
                self._next()
        if tgt is None:      # the drive is over: stand still, or keep rolling at this speed
            tgt = Target(mode="hold") if o.v_x < 0.3 else Target(v=o.v_x)
        return self.ctl.command(o, tgt)

    def finish(self, t: float) -> None:
        if self.ctx.log and self.ctx.log[-1]["t_end"] is None:
            self.ctx.log[-1]["t_end"] = t


# --------------------------------------------------------------------------------------------
def _light():
    return LoadCase({"driver": 78.0})


def _medium():
    return LoadCase({"driver": 78.0, "passenger": 64.0, "rear_left": 30.0}, cargo_kg=60.0)


def _heavy():
    return LoadCase({"driver": 92.0, "passenger": 81.0, "rear_left": 74.0, "rear_center": 68.0,
                     "rear_right": 77.0}, cargo_kg=120.0)


def _mixed(name, load, desc):
    return Scenario(
        name, desc, duration_s=100.0, load=load,
        road=Road(grade_points=((0.0, 0.0), (300.0, 0.0), (500.0, 0.04), (800.0, 0.04),
                                (1000.0, -0.03), (1300.0, -0.03), (1500.0, 0.0))),
        drive=[Standstill(2.0), City(duration_s=42.0), Highway(duration_s=30.0, speed_kmh=100.0),
               Brake(0.0, decel=2.5), Standstill(3.0)])


def _excitation(surface):
    return Scenario(
        f"excitation_{surface}",
        f"Paper C active excitation on {surface}: front torque ramps while the rear axle holds the "
        "speed, once with the rear brakes and once with rear regeneration.",
        duration_s=45.0, load=_light(), init_speed_kmh=50.0,
        road=Road((Segment(0.0, surface),)),
        drive=[Cruise(50.0, 3.0), Excitation(50.0, hold="brake",
                                            torque_rate_nms=_EXCITATION_RATE[surface]),
               Cruise(50.0, 3.0),
               Excitation(50.0, hold="regen", torque_rate_nms=_EXCITATION_RATE[surface]),
               Cruise(50.0, 3.0), Brake(0.0, 2.0), Standstill(3.0)])


_EXCITATION_RATE = {"dry": 60.0, "wet": 35.0, "snow": 20.0}


def _mixed_long():
    """Five minutes over dry, wet and snow with long straight constant-speed stretches and no
    scripted excitation: the closed loop's drive (:mod:`canest.sim.closed_loop`)."""
    return Scenario(
        "mixed_long", "Five minutes of city, straight cruising, corners and highway over dry "
        "(0–1300 m), wet (1300–2400 m), snow (2400–3000 m) and dry again; no scripted "
        "excitation (for the closed loop: canest's planner excites).",
        duration_s=320.0, load=_light(),
        road=Road((Segment(0.0, "dry"), Segment(1300.0, "wet"), Segment(2400.0, "snow"),
                   Segment(3000.0, "dry")),
                  grade_points=((0.0, 0.0), (600.0, 0.0), (800.0, 0.02), (1100.0, 0.02),
                                (1300.0, 0.0))),
        drive=[Standstill(2.0), City(duration_s=40.0, max_kmh=50.0), Accelerate(60.0, 1.5),
               Cruise(60.0, until_m=900.0), Corner(80.0, 45.0, angle_deg=90.0, direction="left"),
               Cruise(50.0, 8.0), Cruise(55.0, until_m=2000.0), LaneChange(3.5, 4.0, "left"),
               Corner(100.0, 45.0, angle_deg=60.0, direction="right"),
               Cruise(45.0, until_m=2950.0), Cruise(70.0, 30.0), Highway(duration_s=20.0, speed_kmh=100.0),
               Brake(0.0, 2.5), Standstill(3.0)])


LIBRARY: dict[str, Callable[[], Scenario]] = {
    "city": lambda: Scenario("city", "Stop-and-go city driving up to 50 km/h with junction turns.",
                             duration_s=120.0, drive=[Standstill(2.0), City()]),
    "highway": lambda: Scenario("highway", "Highway at 90–130 km/h with lane changes and curves.",
                                duration_s=120.0, init_speed_kmh=80.0, drive=[Highway()]),
    "hard_acceleration": lambda: Scenario(
        "hard_acceleration", "Full-pedal launches from rest with traction control, then braking.",
        duration_s=34.0, drive=[Standstill(2.0), Accelerate(100.0, hard=True), Cruise(100.0, 3.0),
                                Brake(0.0, 3.0), Standstill(2.0), Accelerate(60.0, hard=True),
                                Brake(0.0, 3.0), Standstill(2.0)]),
    "braking": lambda: Scenario(
        "braking", "Moderate stops and an ABS stop from 100 km/h.", duration_s=48.0,
        init_speed_kmh=60.0,
        drive=[Cruise(60.0, 3.0), Brake(0.0, 2.0), Standstill(2.0), Accelerate(80.0, 2.5),
               Brake(20.0, 4.0), Accelerate(100.0, 2.5), Cruise(100.0, 2.0),
               Brake(0.0, hard=True), Standstill(3.0)]),
    "cornering": lambda: Scenario(
        "cornering", "Steady-state circles left and right at rising speed (a_y up to ~5 m/s²).",
        duration_s=76.0, init_speed_kmh=30.0,
        drive=[Corner(40.0, 30.0, angle_deg=None, duration_s=12.0, direction="left"),
               Corner(40.0, 40.0, angle_deg=None, duration_s=12.0, direction="left"),
               Corner(40.0, 50.0, angle_deg=None, duration_s=12.0, direction="right"),
               Corner(60.0, 60.0, angle_deg=None, duration_s=12.0, direction="right"),
               Brake(0.0, 2.5), Standstill(2.0)]),
    "lane_change": lambda: Scenario(
        "lane_change", "Lane changes at 60, 90 and 120 km/h.", duration_s=45.0, init_speed_kmh=60.0,
        drive=[Cruise(60.0, 2.0), LaneChange(3.5, 3.0, "left"), LaneChange(3.5, 3.0, "right"),
               Cruise(90.0, 8.0), LaneChange(3.5, 3.5, "left"), LaneChange(3.5, 3.5, "right"),
               Cruise(120.0, 10.0), LaneChange(3.5, 4.0, "left"), LaneChange(3.5, 4.0, "right"),
               Cruise(120.0, 3.0)]),
    "coast_down": lambda: Scenario(
        "coast_down", "A coast-down in neutral from 120 to 40 km/h on a level dry road, no wind "
        "(drag and rolling resistance alone).", duration_s=118.0, init_speed_kmh=120.0, load=_light(),
        drive=[Cruise(120.0, 3.0), Coast(until_kmh=40.0), Brake(0.0, 2.0)]),
    "standstill": lambda: Scenario(
        "standstill", "At rest with the brake held, occupants getting in, then a start from rest "
        "on a 6 % grade.", duration_s=30.0, road=Road(grade_points=((-50.0, 0.06), (200.0, 0.06))),
        load=LoadCase({"driver": 78.0}),
        drive=[Standstill(10.0, occupants={"driver": 78.0, "passenger": 64.0}),
               Accelerate(30.0, 1.5), Cruise(30.0, 4.0), Brake(0.0, 2.0), Standstill(5.0)]),
    "brake_fade": lambda: Scenario(
        "brake_fade", "Repeated friction-brake stops from 100 km/h at 5 m/s² (regeneration off): "
        "the discs heat up and the brake gains fade.", duration_s=80.0, load=_light(),
        vehicle={"front": {"regen_torque_max_nm": 0.0}, "rear": {"regen_torque_max_nm": 0.0}},
        drive=[Standstill(1.0)] + [m for _ in range(4) for m in (
            Accelerate(100.0, 3.0), Brake(0.0, 5.0), Standstill(1.0))]),
    "mixed_light": lambda: _mixed("mixed_light", _light(), "City, grades and highway with the driver "
                                  "alone."),
    "mixed_medium": lambda: _mixed("mixed_medium", _medium(), "City, grades and highway with three "
                                   "occupants and 60 kg of cargo."),
    "mixed_heavy": lambda: _mixed("mixed_heavy", _heavy(), "City, grades and highway, five occupants "
                                  "and 120 kg of cargo."),
    "cornering_occupancy": lambda: Scenario(
        "cornering_occupancy", "Circles and lane changes; occupants get in and out at stops "
        "(seatbelt flags, l_f and I_z change).", duration_s=125.0, load=_light(),
        drive=[Standstill(3.0),
               Corner(40.0, 40.0, angle_deg=None, duration_s=8.0, direction="left"),
               LaneChange(3.5, 3.0), Standstill(6.0, occupants={"driver": 78.0, "passenger": 64.0}),
               Corner(40.0, 40.0, angle_deg=None, duration_s=8.0, direction="right"),
               LaneChange(3.5, 3.0, "right"),
               Standstill(6.0, occupants={"driver": 78.0, "rear_left": 80.0, "rear_center": 72.0,
                                          "rear_right": 69.0}),
               Corner(40.0, 40.0, angle_deg=None, duration_s=8.0, direction="left"),
               LaneChange(3.5, 3.0),
               Standstill(6.0, occupants={"driver": 78.0}, cargo_kg=150.0),
               Corner(40.0, 40.0, angle_deg=None, duration_s=8.0, direction="right"),
               Brake(0.0, 2.5), Standstill(2.0)]),
    "excitation_surfaces": lambda: Scenario(
        "excitation_surfaces", "One drive over dry (0–400 m), wet (400–800 m) and snow (from 800 m) "
        "with a brake-held excitation on each surface.", duration_s=85.0, load=_light(),
        init_speed_kmh=50.0,
        road=Road((Segment(0.0, "dry"), Segment(400.0, "wet"), Segment(800.0, "snow"))),
        drive=[Cruise(50.0, 3.0), Excitation(50.0, torque_rate_nms=60.0, settle_s=1.0),
               Cruise(50.0, until_m=440.0), Excitation(50.0, torque_rate_nms=35.0, settle_s=1.0),
               Cruise(50.0, until_m=840.0), Excitation(50.0, torque_rate_nms=20.0, settle_s=1.0),
               Brake(0.0, 2.0), Standstill(2.0)]),
    "mixed_long": _mixed_long,
    "excitation_dry": lambda: _excitation("dry"),
    "excitation_wet": lambda: _excitation("wet"),
    "excitation_snow": lambda: _excitation("snow"),
}


def get_scenario(name: str) -> Scenario:
    """A library scenario by name, or a TOML scenario file by path."""
    if name in LIBRARY:
        return LIBRARY[name]()
    if name.endswith(".toml"):
        return load_scenario_file(name)
    raise KeyError(f"unknown scenario {name!r} (known: {', '.join(LIBRARY)}; or a .toml file)")


def scenario_from_dict(d: dict[str, Any], source: str = "<scenario>") -> Scenario:
    d = dict(d)
    try:
        drive = []
        for i, m in enumerate(d.pop("drive", [])):
            m = dict(m)
            kind = m.pop("kind", None)
            if kind not in MANOEUVRES:
                raise ValueError(f"drive[{i}].kind: unknown manoeuvre {kind!r} "
                                 f"(known: {', '.join(MANOEUVRES)})")
            try:
                drive.append(MANOEUVRES[kind](**m))
            except TypeError as e:
                raise ValueError(f"drive[{i}] ({kind}): {e}") from None
        road_d = d.pop("road", {})
        segs = tuple(Segment(**s) for s in road_d.get("segments", [{"start_m": 0.0}]))
        grade = tuple((float(a), float(b)) for a, b in road_d.get("grade_points", []))
        load_d = d.pop("load", {})
        load = LoadCase(dict(load_d.get("occupants", {"driver": 78.0})), float(load_d.get("cargo_kg", 0.0)))
        wind = tuple(d.pop("wind_east_north_mps", (0.0, 0.0)))
        return Scenario(name=d.pop("name"), description=d.pop("description", ""), drive=drive,
                        duration_s=float(d.pop("duration_s")), road=Road(segs, grade), load=load,
                        wind_east_north_mps=wind, **d)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{source}: {e}") from None


def load_scenario_file(path) -> Scenario:
    p = Path(path)
    return scenario_from_dict(tomllib.loads(p.read_text(encoding="utf-8")), source=str(p))
