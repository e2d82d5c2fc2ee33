"""Manoeuvres: the parts a simulated drive is made of, each a dataclass with a ``run(ctx)`` generator.

Each manoeuvre is a small dataclass (its parameters, nothing else) whose ``run(ctx)`` is a
generator: it yields one :class:`~canest.sim.driver.Target` per control period, reading the
vehicle's state from ``ctx.obs`` (a :class:`Context`), and returns when done. ``City`` and
``Highway`` are made of the primitive ones, drawn with the scenario's seed. ``MANOEUVRES`` maps
each ``kind`` (the name a TOML scenario's ``[[drive]]`` uses) to its class; the scenarios that
sequence them are in :mod:`canest.sim.scenarios`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, ClassVar, Iterator, Optional

import numpy as np

from .driver import Controllers, Target
from .params import LoadCase
from .vehicle import Observation

KMH = 1 / 3.6
MANOEUVRES: dict[str, type] = {}


def manoeuvre(cls):
    """Register a manoeuvre dataclass under its ``kind``."""
    MANOEUVRES[cls.kind] = cls
    return dataclass(cls)


class Context:
    """What a running manoeuvre sees: the observation, the clock, the seeded rng, the load."""

    def __init__(self, ctl: Controllers, rng: np.random.Generator, load: LoadCase, t_end: float):
        self.ctl, self.rng, self.load, self.t_end = ctl, rng, load, t_end
        self.obs: Observation = Observation()
        self.t = 0.0
        self.excitations: list[dict] = []
        self.log: list[dict] = []

    @property
    def v(self) -> float:
        return self.obs.v_x


def _until(ctx: Context, duration: float, **target) -> Iterator[Target]:
    t0 = ctx.t
    while ctx.t - t0 < duration - 1e-9:
        yield Target(**target)


def _reach_speed(ctx: Context, v: float, accel: float = 1.5, decel: float = 2.0,
                 timeout: float = 60.0, tol: float = 0.4) -> Iterator[Target]:
    t0 = ctx.t
    while abs(ctx.v - v) > tol and ctx.t - t0 < timeout:
        yield Target(v=v, accel=accel, decel=decel)


def _speed_change(ctx: Context, going: Callable[[], bool], target: Target,
                  timeout: float = 60.0) -> Iterator[Target]:
    """Hold ``target`` while ``going()`` (at most ``timeout``), then restart the speed reference
    from the speed reached (accelerate and brake)."""
    t0 = ctx.t
    while going() and ctx.t - t0 < timeout:
        yield target
    ctx.ctl.reset_speed(max(ctx.v, 0.0))


# --------------------------------------------------------------------------------------------
@manoeuvre
class Standstill:
    """Stop (if moving) and stand still with the brake held; occupants may change halfway."""

    kind: ClassVar[str] = "standstill"
    duration_s: float = 5.0
    occupants: Optional[dict] = None      # new occupancy {seat: kg}; None keeps it
    cargo_kg: Optional[float] = None

    def run(self, ctx: Context):
        while ctx.v > 0.05:
            yield Target(v=0.0, decel=2.5)
        t0, changed = ctx.t, self.occupants is None and self.cargo_kg is None
        while ctx.t - t0 < self.duration_s - 1e-9:
            load = None
            if not changed and ctx.t - t0 >= 0.5 * self.duration_s:
                load = LoadCase(dict(self.occupants) if self.occupants is not None else dict(ctx.load.occupants),
                                self.cargo_kg if self.cargo_kg is not None else ctx.load.cargo_kg)
                ctx.load, changed = load, True
            yield Target(mode="hold", load=load)


@manoeuvre
class Cruise:
    """Drive at a speed for a while (reaching it with the given rates), optionally on a curve."""

    kind: ClassVar[str] = "cruise"
    speed_kmh: float = 50.0
    duration_s: float = 10.0
    accel: float = 1.5
    decel: float = 2.0
    curvature: float = 0.0
    until_m: Optional[float] = None     # instead of the duration: until this travelled distance

    def run(self, ctx):
        tgt = dict(v=self.speed_kmh * KMH, accel=self.accel, decel=self.decel, curvature=self.curvature)
        if self.until_m is None:
            yield from _until(ctx, self.duration_s, **tgt)
            return
        t0 = ctx.t
        while ctx.obs.distance < self.until_m and ctx.t - t0 < 3600.0:
            yield Target(**tgt)


@manoeuvre
class Accelerate:
    """Accelerate to a speed; ``hard`` is full pedal with traction control."""

    kind: ClassVar[str] = "accelerate"
    to_kmh: float = 50.0
    accel: float = 2.0
    hard: bool = False

    def run(self, ctx):
        v = self.to_kmh * KMH
        yield from _speed_change(ctx, lambda: ctx.v < v - 0.3,
                                 Target(v=v, accel=self.accel, mode="full_throttle" if self.hard else "drive"))


@manoeuvre
class Brake:
    """Brake to a speed (0: to a stop); ``hard`` is a pedal stab with ABS."""

    kind: ClassVar[str] = "brake"
    to_kmh: float = 0.0
    decel: float = 3.0
    hard: bool = False

    def run(self, ctx):
        v = self.to_kmh * KMH
        yield from _speed_change(ctx, lambda: ctx.v > v + 0.05,
                                 Target(v=v, decel=self.decel, mode="hard_brake" if self.hard else "drive"))
        if v <= 0.0:
            yield from _until(ctx, 1.0, mode="hold")


@manoeuvre
class Coast:
    """Roll with no torque and no brake (gear N): a coast-down."""

    kind: ClassVar[str] = "coast"
    until_kmh: Optional[float] = 15.0
    duration_s: Optional[float] = None
    neutral: bool = True

    def run(self, ctx):
        t0 = ctx.t
        while True:
            if self.until_kmh is not None and ctx.v <= self.until_kmh * KMH:
                break
            if self.duration_s is not None and ctx.t - t0 >= self.duration_s:
                break
            if ctx.t - t0 > 600.0:
                break
            yield Target(mode="coast", gear=2 if self.neutral else 3)
        ctx.ctl.reset_speed(ctx.v)


@manoeuvre
class Corner:
    """Slow to a speed, then a circular arc of a radius (an angle, or a duration) with clothoid-like
    transitions of curvature."""

    kind: ClassVar[str] = "corner"
    radius_m: float = 50.0
    speed_kmh: float = 40.0
    angle_deg: Optional[float] = 90.0
    duration_s: Optional[float] = None
    direction: str = "left"
    transition_s: float = 1.5

    def run(self, ctx):
        v = self.speed_kmh * KMH
        yield from _reach_speed(ctx, v, timeout=20.0)
        k0 = (1.0 if self.direction == "left" else -1.0) / self.radius_m
        hold = self.duration_s if self.duration_s is not None else max(
            0.0, math.radians(self.angle_deg or 0.0) * self.radius_m / v - self.transition_s)
        t0 = ctx.t
        total = 2 * self.transition_s + hold
        while ctx.t - t0 < total - 1e-9:
            tau = ctx.t - t0
            ramp = min(1.0, tau / self.transition_s, (total - tau) / self.transition_s)
            yield Target(v=v, curvature=k0 * max(0.0, ramp))


@manoeuvre
class LaneChange:
    """A single lane change: lateral offset y(τ) = W (τ/T − sin(2πτ/T)/2π), κ = y''/v²."""

    kind: ClassVar[str] = "lane_change"
    width_m: float = 3.5
    duration_s: float = 4.0
    direction: str = "left"
    speed_kmh: Optional[float] = None

    def run(self, ctx):
        v = self.speed_kmh * KMH if self.speed_kmh is not None else max(ctx.v, 5.0)
        sgn = 1.0 if self.direction == "left" else -1.0
        T, t0 = self.duration_s, ctx.t
        while ctx.t - t0 < T - 1e-9:
            tau = ctx.t - t0
            ydd = self.width_m * 2 * math.pi / T ** 2 * math.sin(2 * math.pi * tau / T)
            yield Target(v=v, curvature=sgn * ydd / max(ctx.v, 3.0) ** 2)


@manoeuvre
class Steer:
    """A fixed steering-wheel angle at a held speed (steady-state cornering)."""

    kind: ClassVar[str] = "steer"
    speed_kmh: float = 40.0
    steering_wheel_deg: float = 30.0
    duration_s: float = 10.0

    def run(self, ctx):
        yield from _until(ctx, self.duration_s, v=self.speed_kmh * KMH,
                          steering_wheel=math.radians(self.steering_wheel_deg))


@manoeuvre
class Excitation:
    """Paper C active excitation: front torque ramp, rear brakes (or regen) hold the speed."""

    kind: ClassVar[str] = "excitation"
    speed_kmh: Optional[float] = None     # None: the present speed
    hold: str = "brake"                   # "brake" | "regen"
    torque_rate_nms: float = 60.0         # front motor shaft torque ramp, N·m/s
    max_slip: float = 0.12                # end the ramp when a front wheel slips this much
    max_rear_slip: float = 0.2            # … or a rear wheel (holding the speed) this much
    max_duration_s: float = 8.0
    settle_s: float = 3.0
    axle: str = "front"

    def __post_init__(self):
        if self.axle != "front":
            raise ValueError("excitation: only axle = 'front' is modelled (rear holds the speed)")
        if self.hold not in ("brake", "regen"):
            raise ValueError("excitation: hold must be 'brake' or 'regen'")

    def run(self, ctx):
        v = self.speed_kmh * KMH if self.speed_kmh is not None else max(ctx.v, 5.0)
        yield from _reach_speed(ctx, v, timeout=30.0)
        yield from _until(ctx, self.settle_s, v=v)
        ctl = ctx.ctl
        nom = ctl.nom
        t0 = ctx.t
        tq0 = max(ctl.force, 0.0) * ctl.front_share * nom.wheel_radius_m / nom.gear_front
        tq, reason = tq0, "duration"
        tmax = ctl.p.front.torque_max_nm
        while True:
            tau = ctx.t - t0
            tq = tq0 + self.torque_rate_nms * tau
            o = ctx.obs
            if max(o.slip[0], o.slip[1]) > self.max_slip:
                reason = "front_slip"
                break
            if min(o.slip[2], o.slip[3]) < -self.max_rear_slip:
                reason = "rear_slip"
                break
            if tq >= tmax:
                reason = "torque_limit"
                break
            if tau >= self.max_duration_s:
                break
            yield Target(v=v, mode="excite", excite_torque=tq, excite_hold=self.hold)
        ctx.excitations.append(dict(t_start=t0, t_end=ctx.t, axle=self.axle, hold=self.hold,
                                    speed_mps=v, torque_rate_nms=self.torque_rate_nms,
                                    end_reason=reason))
        t1, tq1 = ctx.t, tq
        while ctx.t - t1 < 1.0:
            f = (ctx.t - t1) / 1.0
            yield Target(v=v, mode="excite", excite_torque=tq1 + (tq0 - tq1) * f,
                         excite_hold=self.hold)
        yield from _until(ctx, 2.0, v=v)


@manoeuvre
class City:
    """Stop-and-go city driving with turns at junctions, drawn from the scenario's seed."""

    kind: ClassVar[str] = "city"
    duration_s: Optional[float] = None     # None: until the end of the run
    max_kmh: float = 50.0

    def run(self, ctx):
        end = ctx.t_end if self.duration_s is None else ctx.t + self.duration_s
        rng = ctx.rng
        while ctx.t < end - 5.0:
            parts = [Accelerate(float(rng.uniform(25.0, self.max_kmh)), accel=float(rng.uniform(1.2, 2.5))),
                     Cruise(float(rng.uniform(25.0, self.max_kmh)),
                            float(rng.uniform(4.0, 12.0)))]
            if rng.random() < 0.6:
                parts.append(Corner(float(rng.uniform(12.0, 25.0)), float(rng.uniform(15.0, 22.0)),
                                    angle_deg=90.0, direction="left" if rng.random() < 0.5 else "right"))
                parts.append(Cruise(float(rng.uniform(30.0, self.max_kmh)), float(rng.uniform(3.0, 8.0))))
            parts += [Brake(0.0, decel=float(rng.uniform(1.5, 3.0))),
                      Standstill(float(rng.uniform(2.0, 6.0)))]
            for m in parts:
                if ctx.t >= end:
                    return
                yield from m.run(ctx)


@manoeuvre
class Highway:
    """Highway cruising with speed changes, gentle curves and lane changes."""

    kind: ClassVar[str] = "highway"
    duration_s: Optional[float] = None
    speed_kmh: float = 110.0

    def run(self, ctx):
        end = ctx.t_end if self.duration_s is None else ctx.t + self.duration_s
        rng = ctx.rng
        yield from Accelerate(self.speed_kmh, accel=2.5).run(ctx)
        v = self.speed_kmh
        while ctx.t < end:
            r = rng.random()
            if r < 0.35:
                m = LaneChange(3.5, float(rng.uniform(3.5, 6.0)), "left" if rng.random() < 0.5 else "right")
            elif r < 0.6:
                v = float(np.clip(v + rng.choice([-15.0, -10.0, 10.0, 15.0]), 80.0, 130.0))
                m = Cruise(v, float(rng.uniform(6.0, 12.0)), accel=1.0, decel=1.0)
            else:
                k = float(rng.choice([-1.0, 1.0])) / float(rng.uniform(400.0, 1000.0))
                m = Cruise(v, float(rng.uniform(5.0, 12.0)), curvature=k)
            yield from m.run(ctx)
