"""The faults a logger's CAN stream can carry, shared by the fault-injection tests.

Each fault is a small streaming transform (:class:`Fault`): ``frames(f)`` turns one frame into
the frames the pipeline gets instead (none, itself, a changed copy, two copies), ``after(pipe,
f)`` runs after the pipeline processed it (NaN published on the signal bus). A fault is active
for the frames whose original time lies in ``(t0 + start, t0 + start + duration)``; a clock step
stays from ``start`` on. The same objects transform a recorded list (:meth:`Fault.apply`) and a
live stream (the closed loop, frame by frame), so every test injects the same faults.

The messages and signals are those of ``dbc/vehicle.dbc`` as ``config/demo-ev.toml`` maps them.
"""
from __future__ import annotations

import collections
import math
from typing import Callable, Optional

import cantools
import numpy as np

from canest.decode import checksum as cks
from canest.frame import Frame
from canest.pipeline import LivePipeline

from conftest import ROOT

DB = cantools.database.load_file(str(ROOT / "dbc" / "vehicle.dbc"))
WSM = DB.get_message_by_name("WHEEL_SPEEDS")
IMU = DB.get_message_by_name("IMU")
EM_FRONT = DB.get_message_by_name("EM_FRONT")
EM_REAR = DB.get_message_by_name("EM_REAR")
GPSVM = DB.get_message_by_name("GPS_VELOCITY")
GPSPM = DB.get_message_by_name("GPS_POSITION")
WS, GPSV, GPSP = WSM.frame_id, GPSVM.frame_id, GPSPM.frame_id


def with_data(f: Frame, data) -> Frame:
    return Frame(f.timestamp, f.channel, f.arbitration_id, f.is_extended, f.is_fd, bytes(data))


def with_time(f: Frame, t: float) -> Frame:
    return Frame(t, f.channel, f.arbitration_id, f.is_extended, f.is_fd, f.data)


def reencode(f: Frame, msg, _scaling: bool = True, **changes) -> Frame:
    """The frame with some signals changed (physical values, or raw ones with ``_scaling=False``),
    its counter kept and its CRC recomputed."""
    sig = msg.decode(f.data, decode_choices=False, scaling=_scaling)
    sig.update(changes)
    d = bytearray(msg.encode(sig, scaling=_scaling, strict=False))
    if any(s.name == "CHECKSUM" for s in msg.signals):
        cks.fill(msg.frame_id, d, 7, "crc8_sae_j1850")
    return with_data(f, d)


def raw_reencode(f: Frame, msg, **raw) -> Frame:
    return reencode(f, msg, _scaling=False, **raw)


class Fault:
    """One fault on the frame stream (see the module docstring). Subclasses change ``on``."""

    shift = 0.0          # clock step from ``start`` on (s)

    def __init__(self, name: str, t0: float, start: float, duration: float):
        self.name, self.t0, self.start, self.duration = name, t0, start, duration

    @property
    def end(self) -> float:
        """End of the fault, relative to t0 (a clock step: the step itself)."""
        return self.start + (0.0 if self.shift else self.duration)

    def active(self, f: Frame) -> bool:
        return self.start < f.timestamp - self.t0 < self.start + self.duration

    def on(self, f: Frame) -> list[Frame]:
        return [f]

    def frames(self, f: Frame) -> list[Frame]:
        return self.on(f) if self.active(f) else [f]

    def after(self, pipe, f: Frame) -> None:
        pass

    def apply(self, frames: list[Frame]) -> list[Frame]:
        return [g for f in frames for g in self.frames(f)]


class Drop(Fault):
    """Frames of some IDs (all: ``ids=None``) do not arrive."""

    def __init__(self, *a, ids: Optional[tuple] = None):
        super().__init__(*a)
        self.ids = ids

    def on(self, f):
        return [] if self.ids is None or f.arbitration_id in self.ids else [f]


class Modify(Fault):
    """Frames of some IDs arrive changed by ``fn``."""

    def __init__(self, *a, ids: tuple = (), fn: Callable[[Frame], Frame] = lambda f: f):
        super().__init__(*a)
        self.ids, self.fn = ids, fn

    def on(self, f):
        return [self.fn(f)] if f.arbitration_id in self.ids else [f]


class CounterJumps(Fault):
    """Every 10th WHEEL_SPEEDS frame arrives with its counter 5 ahead (well-formed CRC)."""

    k = 0

    def on(self, f):
        if f.arbitration_id == WS:
            self.k += 1
            if self.k % 10 == 0:
                c = WSM.decode(f.data, decode_choices=False, scaling=False)["COUNTER"]
                f = raw_reencode(f, WSM, COUNTER=(c + 5) % 16)
        return [f]


class Frozen(Fault):
    """WHEEL_SPEED_RR frozen at its value when the fault begins (frames stay well-formed)."""

    value = None

    def on(self, f):
        if f.arbitration_id == WS:
            v = WSM.decode(f.data, decode_choices=False)["WHEEL_SPEED_RR"]
            self.value = v if self.value is None else self.value
            f = reencode(f, WSM, WHEEL_SPEED_RR=self.value)
        return [f]


class Duplicates(Fault):
    """Every frame twice (10 µs apart)."""

    def on(self, f):
        return [f, with_time(f, f.timestamp + 1e-5)]


class ClockStep(Fault):
    """The logger clock steps by ``shift`` at ``start`` and runs on from there."""

    def __init__(self, *a, shift: float):
        super().__init__(*a)
        self.shift = shift

    def frames(self, f):
        return [with_time(f, f.timestamp + self.shift)] if f.timestamp - self.t0 >= self.start else [f]


NAN_ROLES = {IMU.frame_id: ("accel_x",), EM_REAR.frame_id: ("em_torque_rear",), WS: ("wheel_speed_fl",)}


class NanValues(Fault):
    """NaN values that arrive as valid (an IEEE float signal reading NaN): accel_x,
    em_torque_rear and wheel_speed_fl published on the signal bus right after the frame that
    carries the role."""

    def after(self, pipe, f):
        if self.active(f):
            for r in NAN_ROLES.get(f.arbitration_id, ()):
                pipe.bus.publish(f.timestamp, r, math.nan, True)


def _xor_crc(f):
    d = bytearray(f.data)
    d[7] ^= 0x5A
    return with_data(f, d)


# name: (factory(name, t0, start, duration), default duration s)
FAULTS = {
    "stale_signal": (lambda *a: Drop(*a, ids=(EM_FRONT.frame_id,)), 3.0),   # front motor torque/speed
    "counter_jumps": (CounterJumps, 3.0),
    "checksum_errors": (lambda *a: Modify(*a, ids=(WS, IMU.frame_id), fn=_xor_crc), 3.0),
    "nan_values": (NanValues, 3.0),
    # GNSS speed and heading beyond the DBC's [min|max] (655 m/s, 655°)
    "out_of_range_gps": (lambda *a: Modify(*a, ids=(GPSV,), fn=lambda f: raw_reencode(
        f, GPSVM, GPS_SPEED=0xFFFF, GPS_HEADING=0xFFFF)), 3.0),
    # the rear motor's torque at its full scale (1638 N·m)
    "out_of_range_torque": (lambda *a: Modify(*a, ids=(EM_REAR.frame_id,), fn=lambda f: raw_reencode(
        f, EM_REAR, EM_TORQUE_REAR=32767)), 1.5),
    # one wheel speed at its full scale (256 km/h, in one frame)
    "out_of_range_wheel": (lambda *a: Modify(*a, ids=(WS,), fn=lambda f: raw_reencode(
        f, WSM, WHEEL_SPEED_FL=0x1FFF)), 1.0),
    # the longitudinal accelerometer at its full scale (+20.47 m/s², over 2 g)
    "out_of_range_accel": (lambda *a: Modify(*a, ids=(IMU.frame_id,), fn=lambda f: raw_reencode(
        f, IMU, ACCEL_X=2047)), 1.0),
    "frozen_wheel_speed": (Frozen, 3.0),
    "gps_dropout": (lambda *a: Drop(*a, ids=(GPSV, GPSP)), 3.0),
    "time_backwards_1h": (lambda *a: ClockStep(*a, shift=-3600.0), 0.0),
    "time_backwards_2s": (lambda *a: ClockStep(*a, shift=-2.0), 0.0),   # an NTP correction
    "time_jump_forward_1h": (lambda *a: ClockStep(*a, shift=3600.0), 0.0),
    "duplicated_frames": (Duplicates, 3.0),
    "silent_bus": (lambda *a: Drop(*a, ids=None), 2.0),
}


def make_fault(name: str, t0: float, start: float, duration: Optional[float] = None) -> Fault:
    """Fault ``name`` from ``start`` s after ``t0``, for ``duration`` s (None: its default)."""
    factory, default = FAULTS[name]
    return factory(name, t0, start, default if duration is None else duration)


class Recorder:
    """Every estimate of every tick of a pipeline, keyed ``(source, name)``, at the tick's time
    on the drive's own clock (a clock step moved the frames, not the drive: the tick's time plus
    the step of the frame that fired it), and the friction records as they close (with that
    time). Checks at every tick that a valid estimate is a finite number with a finite (or
    undefined) std."""

    def __init__(self):
        self.offset = 0.0    # drive time − frame time of the frame being processed
        self.n_in = 0        # frames handed to the pipeline
        self.rec = collections.defaultdict(list)
        self.bad: list = []
        # (drive time of the tick that closed it, drive − frame clock then, the record)
        self.friction_records: list[tuple[float, float, dict]] = []
        self.pipe = None

    def attach(self, pipe) -> None:
        self.pipe = pipe
        self._friction = next((e for e in pipe.chain.estimators if e.name == "friction"), None)
        pipe.on_estimates.append(self.on_estimates)

    def on_estimates(self, t, outs) -> None:
        for src, ests in outs:
            for e in ests:
                if e.valid and (not math.isfinite(e.value) or math.isinf(e.std)):
                    self.bad.append((t, e))
                self.rec[(e.source or src, e.name)].append((t + self.offset, e.value, e.std, bool(e.valid)))
        fr = self._friction
        if fr is not None:
            while len(self.friction_records) < len(fr.records):
                self.friction_records.append((t + self.offset, self.offset,
                                              fr.records[len(self.friction_records)]))

    def arrays(self) -> dict:
        return {k: np.array(v, dtype=float) for k, v in self.rec.items()}

    def process(self, process, f: Frame, fault: Optional[Fault]) -> None:
        """One frame of the drive through the fault into ``process`` (a pipeline's)."""
        for g in (fault.frames(f) if fault is not None else [f]):
            self.offset = f.timestamp - g.timestamp
            self.n_in += 1
            process(g)
        if fault is not None:
            fault.after(self.pipe, f)


def run_frames(loaded, frames, fault: Optional[Fault] = None, estimators=None):
    """The drive through the fault into a live pipeline: (pipeline, recorder). Every frame is
    accounted for (read = decoded + invalid + unknown), no estimator raised, no NaN was valid."""
    pipe = LivePipeline(loaded, estimators=estimators)
    r = Recorder()
    r.attach(pipe)
    for f in frames:
        r.process(pipe.process, f, fault)
    check_pipeline(pipe, r)
    return pipe, r


def check_pipeline(pipe, r: Recorder) -> None:
    st = pipe.decoder.stats
    assert st.frames == r.n_in == st.decoded + st.invalid + st.unknown
    assert not r.bad, r.bad[:5]
    assert not pipe.chain.failures, pipe.chain.failures


def faulty_pipeline_class(fault: Optional[Fault], recorder: Recorder):
    """A LivePipeline whose ``process`` passes every frame through ``fault`` first (for code that
    builds its own pipeline, like the closed loop: monkeypatch ``canest.pipeline.LivePipeline``)."""

    class FaultyPipeline(LivePipeline):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            recorder.attach(self)

        def process(self, f):
            recorder.process(super().process, f, fault)

    return FaultyPipeline
