"""The closed loop: the simulated car drives while canest listens to its CAN bus and requests
excitations, and the car's VCU applies them (thesis sec. 3.6.3 and ch. 6).

Every control period (10 ms) of the kernel (:func:`canest.sim.vehicle.simulate`)::

    kernel rows of the last 10 ms ─▶ sensor models + ECU timing ─▶ CAN frames (vehicle.dbc)
        ─▶ canest LivePipeline (per-frame decode, signal bus, estimator chain + planner, ticks)
        ─▶ Gateway (TX safety: whitelist, rate limit, global enable) ─▶ CANEST_EXCITATION_REQ
        ─▶ the car's VCU (cantools decode, CRC and counter check, 30 ms timeout)
        ─▶ requested axle torques added to the driver's commands ─▶ motors (first-order lag)

The open-loop path (:func:`canest.sim.run.run_scenario` + :func:`~canest.sim.sensors.build_frames`)
is untouched and stays deterministic; this module streams the same sensor models
(:class:`~canest.sim.sensors.SensorModels`) chunk by chunk, with noise generators that carry
on across chunks instead of restarting (so noise stays white), and the same message timing rule
(phase, ``tx_latency`` plus half-normal jitter, rolling counters, checksums). A closed-loop run is
deterministic for a seed too, but its noise draws differ from the open-loop recording's.

The scenario must not script excitations (:class:`~canest.sim.scenarios.Excitation`): the
planner decides. :func:`run_closed_loop` returns the run (a :class:`~canest.sim.run.SimRun`
whose ``excitations`` are the planner's ramps, so the truth JSON describes them), the frames seen
on the bus (inputs and the gateway's outputs) and canest's summary.
"""
from __future__ import annotations

import heapq
import math
from array import array
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Optional

import numpy as np

from ..decode import checksum as _checksum
from ..decode.compiled import compile_message
from ..decode.encode import MessageEncoder
from ..frame import Frame
from .recording import CHANNEL, T0
from .sensors import DEFAULT_CYCLE_MS, SensorModels, _checksum_name, _cycle_ms, _rng, _si_to_dbc
from .vehicle import SRC_COLUMNS, Command, Observation

NCOL = len(SRC_COLUMNS)


class StreamingSensors(SensorModels):
    """:class:`SensorModels` over a source table that fills while the kernel runs."""

    def __init__(self, run_like, seed: int, n_rows: int):
        super().__init__(run_like, seed)
        self.src = np.zeros((n_rows, NCOL), np.float32)
        self._noise: dict[str, np.random.Generator] = {}
        S = self.p.sensors
        if S.body_roll_gradient_rad_per_g or S.body_pitch_gradient_rad_per_g:
            raise ValueError("closed loop: body roll/pitch on the suspension is not streamed "
                             "(set the sensors' body gradients to 0)")

    def noise(self, what, n, std):
        if std <= 0:
            return np.zeros(n)
        g = self._noise.get(what)
        if g is None:
            g = self._noise[what] = _rng(self.seed, "stream_" + what)
        return g.normal(0.0, std, n)

    def role(self, role, rows):
        if role == "steering_wheel_rate":   # causal: a backward difference (no future rows yet)
            d = self.src[:, SRC_COLUMNS.index("delta")]
            prev = np.maximum(rows - 1, 0)
            rate = (d[rows].astype(np.float64) - d[prev]) / self.dt
            return rate * self.p.steering_ratio + self.noise(role, len(rows), 0.01)
        return super().role(role, rows)


@dataclass
class _Msg:
    name: str
    frame_id: int
    is_extended: bool
    step: int
    phase: int
    rng: np.random.Generator
    enc: MessageEncoder
    db_msg: object
    counter: Optional[tuple[str, int, int]] = None      # (signal, next value, modulo)
    sats: float = 11.0
    algo: str = ""
    checksum: Optional[str] = None                      # the CHECKSUM/CRC signal the decoder checks
    mux: Optional[dict] = None                          # multiplexer -> the values it cycles through
    sent: int = 0                                       # frames so far (multiplexer page of the next)


class FrameStream:
    """The vehicle's ECUs, chunk by chunk: the frames sampled at kernel rows [k0, k1)."""

    def __init__(self, cfg, params, models: StreamingSensors, seed: int, dt: float):
        self.cfg, self.p, self.models, self.dt = cfg, params, models, dt
        self.by_signal = {(b.message, b.signal): b for b in cfg.roles.values()}
        self.radius = cfg.vehicle.wheel_radius_m
        self.msgs: list[_Msg] = []
        for db in cfg.databases:
            for msg in db.messages:
                cyc = _cycle_ms(db, msg)
                if cyc <= 0 and any((msg.name, sig.name) in self.by_signal for sig in msg.signals):
                    cyc = DEFAULT_CYCLE_MS      # as the open-loop path: no cycle time, but a role
                if cyc <= 0 or msg.name == "ICE":
                    continue
                rng = _rng(seed, "stream_timing_" + msg.name)
                step = max(1, int(round(cyc * 1e-3 / dt)))
                m = _Msg(msg.name, msg.frame_id, bool(msg.is_extended_frame), step,
                         int(rng.integers(0, step)), rng, MessageEncoder(msg), msg)
                cm = compile_message(msg)       # counter and checksum as the decoder finds them
                for sig in msg.signals:
                    if (cm.counter is not None and sig.name == cm.counter.name
                            and (msg.name, sig.name) not in self.by_signal):
                        m.counter = (sig.name, int(rng.integers(0, 2 ** sig.length)), 2 ** sig.length)
                m.checksum = cm.checksum.name if cm.checksum is not None else None
                m.mux = m.enc.multiplexer_values() or None
                m.algo = _checksum_name(db, msg)
                self.msgs.append(m)

    def frames(self, k0: int, k1: int) -> list[Frame]:
        S = self.p.sensors
        out: list[Frame] = []
        for m in self.msgs:
            first = k0 + ((m.phase - k0) % m.step)
            if first >= k1:
                continue
            rows = np.arange(first, k1, m.step)
            n = len(rows)
            values = {}
            for k, (mux, ids) in enumerate((m.mux or {}).items()):
                values[mux] = np.asarray(ids, dtype=float)[(m.sent + np.arange(n) + k) % len(ids)]
            m.sent += n
            for sig in m.db_msg.signals:
                b = self.by_signal.get((m.name, sig.name))
                if b is not None:
                    values[sig.name] = _si_to_dbc(b, self.models.role(b.role, rows), self.radius)
                elif sig.name in values:
                    continue
                elif m.counter is not None and sig.name == m.counter[0]:
                    name, nxt, mod = m.counter
                    values[name] = (nxt + np.arange(n)) % mod
                    m.counter = (name, (nxt + n) % mod, mod)
                elif sig.name == "DRIVE_MODE":
                    values[sig.name] = self.models.col("drive_mode", rows)
                elif sig.name == "GPS_FIX":
                    values[sig.name] = np.full(n, 3.0)
                elif sig.name == "GPS_NUM_SATS":
                    m.sats = float(np.clip(m.sats + m.rng.choice([-1, 0, 0, 0, 0, 1]), 9, 14))
                    values[sig.name] = np.full(n, m.sats)
            t = rows * self.dt + S.tx_latency_s + np.abs(m.rng.normal(0.0, S.jitter_s, n))
            for i, ti in enumerate(t.tolist()):
                out.append(Frame(T0 + ti, CHANNEL, m.frame_id, m.is_extended, False,
                                 self._encode_one(m, values, i)))
        return out

    @staticmethod
    def _encode_one(m: _Msg, values: dict, i: int) -> bytes:
        """One frame of row ``i`` of ``values`` (the encoder's per-frame path), with its CHECKSUM."""
        data = bytearray(m.enc.encode_one({name: float(v[i]) for name, v in values.items()}))
        if m.algo and m.checksum is not None:
            byte = m.enc.byte_of(m.checksum)
            data[byte] = _checksum.get(m.algo).compute(m.frame_id, bytes(data), byte)
        return bytes(data)


class Vcu:
    """The car's side of CANEST_EXCITATION_REQ: decodes it (cantools), checks the CRC and the
    rolling counter, and holds the last good request for ``timeout_s``; anything else (bad CRC,
    a repeated counter, REQ_ABORT, REQ_ACTIVE = 0, a timeout) is zero torque and no brake.
    ``BRAKE_REQ_REAR_BAR`` is applied to both rear brake lines (on top of the driver's)."""

    def __init__(self, db_message, timeout_s: float = 0.03):
        self.msg = db_message
        self.timeout_s = timeout_s
        self.front = self.rear = 0.0
        self.brake_rear_pa = 0.0
        self.t_rx = -math.inf
        self._counter: Optional[int] = None
        self.received = self.rejected = 0
        self.active_frames = 0
        self.last: dict = {}

    def receive(self, data: bytes, t: float) -> None:
        from ..decode.checksum import get
        self.received += 1
        crc_sig = self.msg.get_signal_by_name("CRC")
        byte = crc_sig.start // 8
        if data[byte] != get("crc8_sae_j1850").compute(self.msg.frame_id, data, byte):
            self.rejected += 1
            return
        d = self.msg.decode(data, decode_choices=False, scaling=True)
        c = int(d["COUNTER"])
        if self._counter is not None and c == self._counter:
            self.rejected += 1           # a frozen sender: not a new request
            return
        self._counter = c
        self.last = d
        if d["REQ_ACTIVE"] >= 0.5 and d["REQ_ABORT"] < 0.5:
            self.front, self.rear = float(d["TORQUE_REQ_FRONT_NM"]), float(d["TORQUE_REQ_REAR_NM"])
            self.brake_rear_pa = float(d.get("BRAKE_REQ_REAR_BAR", 0.0)) * 1e5
            self.active_frames += 1
        else:
            self.front = self.rear = self.brake_rear_pa = 0.0
        self.t_rx = t

    def torques(self, t: float) -> tuple[float, float]:
        if t - self.t_rx > self.timeout_s:
            return 0.0, 0.0
        return self.front, self.rear

    def brake(self, t: float) -> float:
        """The requested rear line pressure (Pa), 0 after a timeout."""
        return 0.0 if t - self.t_rx > self.timeout_s else self.brake_rear_pa


class _CaptureBus:
    """A python-can-like bus that hands what the gateway sends to the car (and records it)."""

    def __init__(self, on_frame: Callable[[int, bytes, bool], None]):
        self.on_frame = on_frame

    def send(self, msg, timeout=None) -> None:
        self.on_frame(msg.arbitration_id, bytes(msg.data), bool(msg.is_extended_id))


@dataclass
class ClosedLoopResult:
    run: object                      # SimRun (excitations: the planner's ramps)
    summary: dict                    # canest's estimates summary (the chain's, as replay gives)
    frames: list                     # every input frame, in time order of arrival
    tx_frames: list                  # the gateway's frames (Frame, channel can0)
    vcu: Vcu
    planner: object
    friction: object
    wall_s: float = 0.0
    truth: list = field(default_factory=list)   # per friction record: the truth μ, C of its window


class ClosedLoopDriver:
    """Wraps the scenario's driver: streams the bus into canest, applies canest's requests."""

    def __init__(self, inner, stream: FrameStream, models: StreamingSensors, src_buf: array,
                 pipeline, gateway, vcu: Vcu, dt: float, keep_frames: bool = True):
        self.inner, self.stream, self.models, self.src_buf = inner, stream, models, src_buf
        self.pipe, self.gw, self.vcu, self.dt = pipeline, gateway, vcu, dt
        self.k_done = 0
        self.pending: list = []
        self._seq = 0
        self.now = T0
        self.frames: list = [] if keep_frames else None
        self.tx_frames: list = []
        self.load_changes = models.run.out.load_changes

    def on_tx(self, frame_id: int, data: bytes, ext: bool) -> None:
        self.tx_frames.append(Frame(self.now, CHANNEL, frame_id, ext, False, data))
        self.vcu.receive(data, self.now)

    def __call__(self, o: Observation) -> Command:
        k = int(round(o.t / self.dt))
        if k > self.k_done:
            rows = np.frombuffer(self.src_buf[self.k_done * NCOL:k * NCOL].tobytes(), np.float32)
            self.models.src[self.k_done:k] = rows.reshape(-1, NCOL)
            for fr in self.stream.frames(self.k_done, k):
                heapq.heappush(self.pending, (fr.timestamp, self._seq, fr))
                self._seq += 1
            self.k_done = k
        self.now = T0 + o.t
        while self.pending and self.pending[0][0] <= self.now:
            fr = heapq.heappop(self.pending)[2]
            self.pipe.process(fr)
            if self.frames is not None:
                self.frames.append(fr)
        cmd = self.inner(o)
        if cmd.load is not None:
            self.load_changes.append((o.t, cmd.load, None))
        tf, tr = self.vcu.torques(self.now)
        if tf or tr:
            cmd.motor_torque_front += tf
            cmd.motor_torque_rear += tr
        pb = self.vcu.brake(self.now)
        if pb > 0.0:
            bp = list(cmd.brake_pressure)
            bp[2] += pb
            bp[3] += pb
            cmd.brake_pressure = bp
        return cmd


def closed_loop_config(loaded, actuation: bool = True):
    """The config with ``[gateway]`` set for the simulated car: transmit CANEST_EXCITATION_REQ
    (``actuation = False``: the planner computes but the gateway's safety layer sends nothing)."""
    from ..config import Gateway
    from ..gateway.outputs import ACTUATION_MESSAGE

    g = Gateway(enabled=actuation, listen_only=not actuation, actuation=True,
                messages=[ACTUATION_MESSAGE], dbc=loaded.model.gateway.dbc)
    return replace(loaded, model=loaded.model.model_copy(update={"gateway": g}))


def run_closed_loop(scenario, seed: int = 0, duration_s: Optional[float] = None, config=None,
                    actuation: bool = True, dt: float = 0.001, keep_frames: bool = True,
                    progress: Optional[Callable[[float], None]] = None,
                    planner_overrides: Optional[dict] = None) -> ClosedLoopResult:
    """Simulate ``scenario`` with canest in the loop (see the module docstring)."""
    import time

    from ..estimators.chain import default_estimators
    from ..control.planner import ExcitationPlanner
    from ..estimators.friction import FrictionEstimator
    from ..gateway import Gateway
    from ..pipeline import LivePipeline
    from .params import inertia_of
    from .recording import _excitation_truth
    from .run import SimRun, prepare
    from .scenarios import Excitation, get_scenario
    from .vehicle import InitialState, simulate

    wall0 = time.monotonic()
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if any(isinstance(m, Excitation) for m in sc.drive):
        raise ValueError(f"scenario {sc.name}: scripts excitations; the closed loop leaves them "
                         "to the planner")
    sc, cfg, p, ss, dur, drv = prepare(sc, seed, duration_s, config, dt)

    n_rows = int(round(dur / dt)) + 1
    run_like = SimpleNamespace(params=p, config=cfg,
                               out=SimpleNamespace(dt=dt, src=None, load_changes=[(0.0, sc.load, inertia_of(p, sc.load))]))
    models = StreamingSensors(run_like, seed, n_rows)
    stream = FrameStream(cfg, p, models, seed, dt)

    live_cfg = closed_loop_config(cfg, actuation)
    chain = default_estimators(live_cfg)
    if planner_overrides:
        chain = [ExcitationPlanner(live_cfg, **planner_overrides) if isinstance(e, ExcitationPlanner) else e
                 for e in chain]
    planner = next(e for e in chain if isinstance(e, ExcitationPlanner))
    friction = next(e for e in chain if isinstance(e, FrictionEstimator))
    friction.follow(planner)
    pipe = LivePipeline(live_cfg, estimators=chain, write_signals=False)
    holder: dict = {}
    bus = _CaptureBus(lambda fid, data, ext: holder["drv"].on_tx(fid, data, ext))
    gw = Gateway.from_config(live_cfg, bus=bus, clock=lambda: holder["drv"].now)
    pipe.on_estimates.append(gw.on_estimates)
    vcu = Vcu(gw.outputs["CANEST_EXCITATION_REQ"].db_message)
    src_buf = array("f")
    cl = ClosedLoopDriver(drv, stream, models, src_buf, pipe, gw, vcu, dt, keep_frames=keep_frames)
    holder["drv"] = cl
    out = simulate(p, sc.road, cl, dur, sc.load, dt=dt, init=InitialState(v_x=sc.init_speed_kmh / 3.6),
                   wind_east_north=tuple(sc.wind_east_north_mps), progress=progress,
                   src_buffer=src_buf)
    drv.finish(dur)
    friction.finish()
    # the planner's ramps as the run's excitations (their truth goes into NAME.truth.json)
    exc = [dict(t_start=a["t_ramp"] - T0, t_end=a["t_end"] - T0, axle="front",
                hold=(a["plan"] or {}).get("hold", "regen"),
                speed_mps=None, torque_rate_nms=(a["plan"] or {}).get("rate_nms"),
                end_reason=a["end"] or a["reason"], planner_outcome=a["outcome"])
           for a in planner.attempts if a["t_ramp"] is not None]
    run = SimRun(sc, seed, dur, p, cfg, out, exc, drv.ctx.log, ss)
    truth = []
    for r in friction.records:
        if r.get("passive") or r.get("t_data_start") is None:
            truth.append(None)
            continue
        t_a, t_b = r["t_data_start"] - T0, r["t_end"] - T0
        try:       # a window whose times are not on the sim clock (a stepped logger clock): no truth
            truth.append(_excitation_truth(run, dict(t_start=t_a, t_end=t_b), 0.0)
                         if 0.0 <= t_a < t_b <= dur else None)
        except ValueError:
            truth.append(None)
    return ClosedLoopResult(run=run, summary=pipe.chain.summary(), frames=cl.frames or [],
                            tx_frames=cl.tx_frames, vcu=vcu, planner=planner, friction=friction,
                            wall_s=time.monotonic() - wall0, truth=truth)


def friction_vs_truth(res: ClosedLoopResult) -> list[dict]:
    """Each excitation window's estimate next to the truth μ (the tyre's peak force coefficient
    at the axle's load over the window) and C."""
    rows = []
    for r, tr in zip(res.friction.records, res.truth):
        if tr is None or r.get("passive"):
            continue
        rows.append(dict(t_start=r["t_start"] - T0, t_end=r["t_end"] - T0, valid=bool(r["valid"]),
                         reason=r.get("reason", ""), mu=r["mu"], mu_std=r["mu_std"],
                         mu_true=tr["peak_friction_coeff"], slip_stiffness=r["slip_stiffness"],
                         slip_stiffness_true=tr["slip_stiffness_n"],
                         max_utilization=r["max_utilization"],
                         high_utilization=bool(r.get("high_utilization")),
                         mu_error=(r["mu"] - tr["peak_friction_coeff"]) if r["mu"] is not None else None))
    return rows


def write_closed_loop(res: ClosedLoopResult, out: Path, gzip_csv: Optional[bool] = None,
                      truth_rate_hz: Optional[float] = None) -> dict:
    """Write what a logger on the bus saw (the car's frames and canest's requests) and the truth."""
    import json

    from ..frame import FrameBatch
    from ..io.writers import write_log
    from .recording import _jsonable, truth_json, truth_paths, truth_stride, truth_table, write_truth_csv

    out = Path(out)
    truth_stride(res.run, truth_rate_hz)
    batch = FrameBatch.from_frames(sorted(res.frames + res.tx_frames, key=lambda f: f.timestamp))
    gz = out.name.endswith(".gz") if gzip_csv is None else gzip_csv
    jpath, cpath = truth_paths(out, gz)
    cols, table = truth_table(res.run, T0, truth_rate_hz)
    write_truth_csv(cpath, cols, table)
    meta = _jsonable(truth_json(res.run, T0, {"log": out.name, "truth_csv": cpath.name,
                                               "frames": len(batch)}, truth_rate_hz))
    meta["closed_loop"] = _jsonable({"planner": res.summary.get("excitation_planner"),
                                     "friction_vs_truth": friction_vs_truth(res),
                                     "vcu": {"received": res.vcu.received, "rejected": res.vcu.rejected,
                                             "active_frames": res.vcu.active_frames}})
    write_log(out, batch)
    jpath.write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    return {"log": out, "truth_json": jpath, "truth_csv": cpath, "frames": len(batch)}
