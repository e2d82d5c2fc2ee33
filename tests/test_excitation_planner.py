"""The excitation planner (sec. 3.6.3): each gate, the CRLB-sized neutral-force ramp, the state
machine, and (hypothesis) that no active request ever leaves the gateway while a gate fails and
that an abort reaches the bus in the next EXCITATION_REQ cycle."""
from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canest.config import Planner, load_config
from canest.control.plan import plan_ramp
from canest.control.planner import ABORT, ABORT_CODES, ARMED, COOLDOWN, DONE, IDLE, RAMP, ExcitationPlanner
from canest.estimators.base import Estimate, TickInputs
from canest.estimators.crlb import crlb
from canest.gateway import Gateway, GatewayError
from canest.sim.closed_loop import closed_loop_config

ROOT = Path(__file__).resolve().parents[1]
DT = 0.01
V = 15.0          # m/s, inside the default speed window
R = 0.33


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "config" / "demo-ev.toml")


@pytest.fixture(scope="module")
def req_msg():
    return cantools.database.load_file(str(ROOT / "dbc" / "canest.dbc")).get_message_by_name(
        "CANEST_EXCITATION_REQ")


class Car:
    """Signals of a straight cruise at V whose front motor follows the planner's request."""

    def __init__(self, cfg, planner):
        self.roles = list(cfg.roles)
        self.p = planner
        self.over: dict[str, float] = {}
        self.invalid: set[str] = set()
        self.aged: set[str] = set()
        self.v = V
        self.mu: Estimate | None = None

    def inputs(self, t):
        vals = {r: 0.0 for r in self.roles}
        for w in ("fl", "fr", "rl", "rr"):
            vals[f"wheel_speed_{w}"] = self.v / R
        vals["accel_z"] = 9.81
        vals["gear"] = 3.0
        for role, base, req in (("em_torque_front", 20.0, self.p.torque_front),
                                ("em_torque_rear", 30.0, self.p.torque_rear)):
            if role in vals:
                vals[role] = base + req
        for w in ("rl", "rr"):      # the rear brake lines follow a brake hold's request
            if f"brake_pressure_{w}" in vals:
                vals[f"brake_pressure_{w}"] = self.p.brake_rear_pa
        vals.update(self.over)
        valid = {r: r not in self.invalid for r in self.roles}
        age = {r: (0.5 if r in self.aged else 0.01) for r in self.roles}
        return TickInputs(t, vals, valid, age)

    def upstream(self, t):
        up = {"vx_mps": Estimate("vx_mps", self.v, 0.05, True, t),
              "fz_fl_n": Estimate("fz_fl_n", 4800.0, 100.0, True, t),
              "fz_fr_n": Estimate("fz_fr_n", 4800.0, 100.0, True, t)}
        if self.mu is not None:
            up["mu"] = self.mu
        return up

    def step(self, t):
        return {e.name: e.value for e in self.p.step(t, self.inputs(t), self.upstream(t))}


def drive(car, t0, t1):
    k0, k1 = int(round(t0 / DT)), int(round(t1 / DT))
    return [(k * DT, car.step(k * DT)) for k in range(k0, k1)]


def ramping(cfg, **over):
    p = ExcitationPlanner(cfg, **over)
    car = Car(cfg, p)
    drive(car, 0.0, 3.0)           # ticks up to 2.99 s: the next tick is 3.0 s
    assert p.state == RAMP and p.torque_front > 0
    return p, car


# ---- the plan ---------------------------------------------------------------------------------
def test_plan_is_the_smallest_utilization_then_the_fewest_samples(cfg):
    p = ExcitationPlanner(cfg)
    o, vc = p.opt, p.vc
    fz, mu, c = 9600.0, 1.0, 15 * 9600.0
    plan = plan_ramp(o, mu, c, fz, vc, 100.0)
    assert plan is not None and plan.std_mu <= o.target_std_mu
    assert crlb(mu, c, fz, o.force_noise_var_n2, plan.util, plan.samples).std_mu <= o.target_std_mu
    # the lowest utilization allowed, or one step lower misses the target even with the longest ramp
    n_max = int(o.max_ramp_s * 100)
    assert plan.util >= o.min_utilization
    if plan.util > o.min_utilization + 1e-9:
        assert crlb(mu, c, fz, o.force_noise_var_n2, plan.util - 0.05, n_max).std_mu > o.target_std_mu
    # one sample fewer misses it
    assert crlb(mu, c, fz, o.force_noise_var_n2, plan.util, plan.samples - 1).std_mu > o.target_std_mu
    assert plan.peak_torque_nm == pytest.approx(plan.util * mu * fz * vc.R / vc.i_f)
    assert plan.rate_nms <= o.max_ramp_rate_nms
    assert plan.rate_nms * plan.duration_s == pytest.approx(plan.peak_torque_nm)
    # a tighter target needs more utilization or more samples
    tight = plan_ramp(Planner(**{**o.model_dump(), "target_std_mu": 0.004}), mu, c, fz, vc, 100.0)
    assert (tight.util, tight.samples) > (plan.util, plan.samples)


def test_plan_limited_by_torque_and_rate(cfg):
    p = ExcitationPlanner(cfg)
    vc = p.vc
    o = Planner(max_front_torque_nm=50.0)
    assert plan_ramp(o, 1.0, 15 * 9600.0, 9600.0, vc, 100.0) is None          # needs ~200 N·m
    low = Planner(max_front_torque_nm=50.0, min_utilization=0.5, target_std_mu=0.012)
    assert plan_ramp(low, 0.2, 15 * 9600.0, 9600.0, vc, 100.0) is not None    # low μ: little torque
    free = plan_ramp(Planner(), 1.0, 15 * 9600.0, 9600.0, vc, 100.0)
    slow = plan_ramp(Planner(max_ramp_rate_nms=0.95 * free.rate_nms), 1.0, 15 * 9600.0, 9600.0, vc, 100.0)
    assert slow.util == free.util and slow.rate_nms <= 0.95 * free.rate_nms + 1e-9
    assert slow.samples > free.samples
    # a rate so low that the ramp outlasts max_ramp_s: no plan
    assert plan_ramp(Planner(max_ramp_rate_nms=20.0), 1.0, 15 * 9600.0, 9600.0, vc, 100.0) is None
    # the planner refuses to arm when no ramp fits: gate "crlb"
    q = ExcitationPlanner(cfg, max_front_torque_nm=50.0)
    car = Car(cfg, q)
    drive(car, 0.0, 3.0)
    assert q.state == IDLE and q.blocked_by == "crlb" and q.torque_front == 0.0


# ---- the neutral-force profile and the state machine -------------------------------------------
def test_ramp_is_vehicle_force_neutral_and_runs_the_state_machine(cfg):
    p = ExcitationPlanner(cfg, cooldown_s=1.0)
    car = Car(cfg, p)
    trace = drive(car, 0.0, 12.0)
    states = [int(o["req_state"]) for _, o in trace]
    seq = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert seq[:5] == [ARMED, RAMP, DONE, COOLDOWN, IDLE]
    plan = p.plan
    vc = p.vc
    t_ramp = next(t for t, o in trace if o["req_state"] == RAMP)
    t_done = next(t for t, o in trace if o["req_state"] == DONE)
    assert t_ramp == pytest.approx(p.opt.arm_s, abs=0.02)
    for t, o in trace:
        tf, tr = o["torque_req_front_nm"], o["torque_req_rear_nm"]
        # the axle forces cancel: T_f i_f / R + T_r i_r / R − 2 k_b p_rear / R = 0 (regeneration
        # or, when that is capped at this speed, the rear friction brakes hold)
        brake = 2 * plan.brake_gain * o["brake_req_rear_bar"] if plan.hold == "brake" else 0.0
        assert abs(tf * vc.i_f + tr * vc.i_r - brake) / vc.R < 1e-6
        assert (tr == 0.0) if plan.hold == "brake" else (o["brake_req_rear_bar"] == 0.0)
        assert (o["req_active"] == 1.0) == (o["req_state"] in (RAMP, DONE))
        if o["req_state"] == RAMP and t < t_done:
            assert tf == pytest.approx(plan.rate_nms * (t - t_ramp), abs=1e-6)
        if o["req_active"] == 0.0:
            assert tf == 0.0 and tr == 0.0
    peak = max(o["torque_req_front_nm"] for _, o in trace)
    assert peak == pytest.approx(plan.peak_torque_nm, rel=0.01)
    assert p.attempts[0]["outcome"] == "done" and p.attempts[0]["end"] == "peak_torque"


def test_target_slip_ends_the_ramp_done_not_abort(cfg):
    p, car = ramping(cfg)
    sl = p.opt.target_slip + 0.005
    car.over.update({"wheel_speed_fl": V * (1 + sl) / R, "wheel_speed_fr": V * (1 + sl) / R})
    car.step(3.0)
    assert p.state == DONE and p.attempts == [] and p._cur["end"] == "target_slip"


def test_ramp_ends_below_the_cars_traction_control(cfg):
    """A front wheel's slip rising towards the car's TCS threshold ends the ramp as DONE
    (``tcs_margin``) before traction control intervenes: the highest wheel, not the mean, and
    extrapolated ``slip_lead_s`` ahead by its recent rate."""
    p = ExcitationPlanner(cfg)
    car = Car(cfg, p)
    o = p.opt
    thr = max(o.tcs_slip_threshold, o.tcs_min_slip_speed_mps / V) - o.tcs_slip_margin
    # one wheel steadily just below the threshold, the axle mean well below the target slip:
    # the ramp goes on
    car.over.update({"wheel_speed_fl": V * (1 + thr - 0.004) / R, "wheel_speed_fr": V / R})
    drive(car, 0.0, 3.2)
    assert p.state == RAMP
    # the same wheel at the threshold less the margin ends it
    car.over["wheel_speed_fl"] = V * (1 + thr + 1e-4) / R
    car.step(3.2)
    assert p.state == DONE and p._cur["end"] == "tcs_margin"
    # a fast-rising slip ends it earlier: at 0.2 /s and 0.06 s look-ahead, 0.012 below the threshold
    # (snow near its peak: the slip runs away faster than the torque rises)
    p, car = ramping(cfg)
    rate = 0.2
    for k in range(60):
        t = 3.0 + k * DT
        sl = rate * k * DT
        car.over["wheel_speed_fl"] = V * (1 + sl) / R
        car.step(t)
        if p.state != RAMP:
            break
    assert p.state == DONE and p._cur["end"] == "tcs_margin"
    assert thr - sl == pytest.approx(rate * o.slip_lead_s, abs=0.004)
    assert all(a["reason"] != "tcs" for a in p.attempts)


def test_brake_hold_when_regeneration_caps_the_plan(cfg):
    """At speed the rear motor's regeneration power cannot hold 0.8 of μ = 1: the rear friction
    brakes hold instead (BRAKE_REQ_REAR_BAR), force neutral, inside the brake limit."""
    p = ExcitationPlanner(cfg)
    o, vc = p.opt, p.vc
    fz, c = 9600.0, 15 * 9600.0
    slow = plan_ramp(o, 1.0, c, fz, vc, 100.0, v=8.0)
    fast = plan_ramp(o, 1.0, c, fz, vc, 100.0, v=V)
    assert slow.hold == "regen" and fast.hold == "brake" and fast.util >= 0.8
    regen_cap = o.max_rear_power_w / (V / vc.R * vc.i_r) * vc.i_r / vc.i_f
    assert fast.peak_torque_nm > regen_cap
    assert plan_ramp(Planner(rear_brake_hold=False), 1.0, c, fz, vc, 100.0, v=V) is None
    assert plan_ramp(Planner(max_rear_brake_pa=50e5), 1.0, c, fz, vc, 100.0, v=V) is None
    # the learned brake gain sizes the pressure
    up = {f"brake_gain_{w}": Estimate(f"brake_gain_{w}", 1.3e-4, 1e-6, True, 0.0) for w in ("rl", "rr")}
    from canest.control.plan import rear_brake_gain
    assert rear_brake_gain(o, up) == pytest.approx(1.3e-4)
    assert rear_brake_gain(o, {}) == o.rear_brake_gain_nm_per_pa
    # through the state machine: the request holds with the brakes, the rear motor adds nothing
    car = Car(cfg, p)
    trace = drive(car, 0.0, 6.0)
    act = [out for _, out in trace if out["req_active"] == 1.0 and out["torque_req_front_nm"] > 0]
    assert act and p.plan.hold == "brake"
    for out in act:
        assert out["torque_req_rear_nm"] == 0.0
        assert 2 * p.plan.brake_gain * out["brake_req_rear_bar"] == pytest.approx(
            out["torque_req_front_nm"] * vc.i_f, rel=1e-9)
        assert out["brake_req_rear_bar"] <= o.max_rear_brake_pa
    assert all(out["brake_req_rear_bar"] == 0.0 for _, out in trace if out["req_active"] == 0.0)


def test_brake_hold_gates(cfg):
    """During a brake hold: the driver braking on top of the request, a front brake, or rear
    pressures that do not follow the request abort at once."""
    def holding():
        p, car = ramping(cfg)
        assert p.plan.hold == "brake"
        drive(car, 3.0, 3.5)
        assert p.state == RAMP and p.brake_rear_pa > 1e5
        return p, car
    p, car = holding()
    car.over["brake_pressure_rl"] = p.brake_rear_pa + 3e5      # the driver's foot on top
    car.step(3.5)
    assert p.state == ABORT and p.abort_reason == "brake"
    p, car = holding()
    car.over["brake_pressure_fr"] = 3e5
    car.step(3.5)
    assert p.abort_reason == "brake"
    p, car = holding()
    car.over.update({"brake_pressure_rl": 0.0, "brake_pressure_rr": 0.0})   # the brakes do not act
    car.step(3.5)
    assert p.abort_reason == "fault"
    o = car.step(3.51)
    assert o["brake_req_rear_bar"] == 0.0 and o["req_active"] == 0.0


# ---- each gate: blocks arming, and aborts a running ramp at once ---------------------------------
V_HI = 30.0
GATES = [
    ("steering", {"steering_wheel_angle": 0.2}),
    ("yaw_rate", {"yaw_rate": -0.1}),
    ("lateral_accel", {"accel_y": 1.5}),
    ("accel_pedal", {"accel_pedal": 0.8}),
    ("brake", {"brake_pressure_fl": 5e5}),
    ("brake", {"brake_pedal": 1.0}),
    ("abs", {"abs_active": 1.0}),
    ("esc", {"esc_active": 1.0}),
    ("tcs", {"tcs_active": 1.0}),
    ("speed_window", {f"wheel_speed_{w}": V_HI / R for w in ("fl", "fr", "rl", "rr")}),
]


@pytest.mark.parametrize("gate,over", GATES, ids=[f"{g}-{next(iter(o))}" for g, o in GATES])
def test_gate_blocks_arming(cfg, gate, over):
    p = ExcitationPlanner(cfg)
    car = Car(cfg, p)
    car.over.update(over)
    if gate == "speed_window":
        car.v = V_HI
    trace = drive(car, 0.0, 4.0)
    assert p.state == IDLE and p.blocked_by == gate
    assert all(o["req_active"] == 0.0 and o["torque_req_front_nm"] == 0.0 for _, o in trace)


@pytest.mark.parametrize("gate,over", GATES, ids=[f"{g}-{next(iter(o))}" for g, o in GATES])
def test_gate_aborts_the_ramp_at_once(cfg, gate, over):
    p, car = ramping(cfg)
    car.over.update(over)
    o = car.step(3.0)
    assert p.state == ABORT and p.abort_reason == gate
    assert o["req_active"] == 0.0 and o["req_abort"] == 1.0
    assert o["torque_req_front_nm"] == 0.0 and o["torque_req_rear_nm"] == 0.0
    assert o["abort_reason"] == ABORT_CODES[gate]
    assert p.attempts[-1]["outcome"] == "aborted" and p.attempts[-1]["reason"] == gate


@pytest.mark.parametrize("how", ["invalid", "stale"])
def test_signals_gate(cfg, how):
    p, car = ramping(cfg)
    (car.invalid if how == "invalid" else car.aged).add("yaw_rate")
    o = car.step(3.0)
    assert p.abort_reason == "signals" and o["req_active"] == 0.0
    q = ExcitationPlanner(cfg)
    car2 = Car(cfg, q)
    (car2.invalid if how == "invalid" else car2.aged).add("wheel_speed_rl")
    drive(car2, 0.0, 4.0)
    assert q.state == IDLE and q.blocked_by == "signals"


def test_slip_and_speed_change_abort(cfg):
    p, car = ramping(cfg)
    car.over.update({"wheel_speed_fl": V * 1.2 / R, "wheel_speed_fr": V * 1.2 / R})
    car.step(3.0)
    assert p.abort_reason == "front_slip"
    p, car = ramping(cfg)
    car.over.update({"wheel_speed_rl": V * 0.8 / R, "wheel_speed_rr": V * 0.8 / R})
    car.step(3.0)
    assert p.abort_reason == "rear_slip"
    p, car = ramping(cfg)
    car.over["accel_x"] = 3.0            # the integrated speed leaves ±1 m/s within 0.4 s
    out = drive(car, 3.0, 3.5)
    assert p.abort_reason == "speed_change"
    t_abort = next(t for t, o in out if o["req_abort"] == 1.0)
    assert t_abort - 3.0 == pytest.approx(1.0 / 3.0, abs=0.02)


def test_heading_and_lateral_deviation_abort(cfg):
    p, car = ramping(cfg, max_lateral_deviation_m=100.0)
    car.over["yaw_rate"] = 0.025         # inside the yaw-rate gate, but the heading drifts
    drive(car, 3.0, 6.0)
    assert p.abort_reason == "heading_change"
    p, car = ramping(cfg)
    car.over["yaw_rate"] = 0.025
    drive(car, 3.0, 6.0)
    assert p.abort_reason == "lateral_deviation"


def test_actuator_fault_aborts(cfg):
    """The front motor does not follow the request (e.g. listen-only: nothing was sent)."""
    p = ExcitationPlanner(cfg)
    car = Car(cfg, p)
    car.over["em_torque_front"] = 20.0
    drive(car, 0.0, 8.0)
    assert p.attempts and p.attempts[0]["reason"] == "fault"
    assert p.attempts[0]["peak_request_nm"] < 60.0


def test_recent_estimate_gate_and_disabled(cfg):
    p = ExcitationPlanner(cfg, refresh_time_s=5.0, refresh_distance_m=1e6)
    car = Car(cfg, p)
    car.mu = Estimate("mu", 1.05, 0.03, True, 0.0, "friction")
    drive(car, 0.0, 4.0)
    assert p.state == IDLE and p.blocked_by == "recent_estimate"
    drive(car, 4.0, 7.5)                  # 5 s after the estimate: allowed again
    assert p.state in (ARMED, RAMP)
    assert p.plan is None or p.plan.mu == pytest.approx(1.05)   # a grippier estimate raises the plan
    q = ExcitationPlanner(cfg, enabled=False)
    car = Car(cfg, q)
    drive(car, 0.0, 4.0)
    assert q.state == IDLE and q.blocked_by == "enabled"


def test_internal_error_drops_the_request(cfg, monkeypatch):
    p, car = ramping(cfg)
    monkeypatch.setattr("canest.kernels.planner.step", lambda *a: 1 / 0)     # a fault in the tick
    o = car.step(3.0)
    assert p.abort_reason == "fault" and o["req_active"] == 0.0 and o["torque_req_front_nm"] == 0.0


def test_config_section_is_validated(tmp_path):
    from canest.config import ConfigError
    src = (ROOT / "config" / "demo-ev.toml").read_text().replace('"../dbc/vehicle.dbc"',
                                                               f'"{ROOT / "dbc" / "vehicle.dbc"}"')
    (tmp_path / "a.toml").write_text(src + "\n[planner]\nmax_slip = 0.1\narm_s = 1\n")
    assert load_config(tmp_path / "a.toml").model.planner.max_slip == 0.1
    (tmp_path / "b.toml").write_text(src + "\n[planner]\nmax_slipp = 0.1\n")
    with pytest.raises(ConfigError, match="max_slipp"):
        load_config(tmp_path / "b.toml")
    (tmp_path / "c.toml").write_text(src + "\n[planner]\nmin_speed_mps = 20\nmax_speed_mps = 10\n")
    with pytest.raises(ConfigError, match="max_speed_mps"):
        load_config(tmp_path / "c.toml")


# ---- the gateway: listen-only by default, the safety layer, decoded frames ---------------------
class Capture:
    def __init__(self):
        self.sent = []

    def send(self, msg, timeout=None):
        self.sent.append((self.now, bytes(msg.data)))


def make_gateway(loaded, cap):
    return Gateway.from_config(loaded, bus=cap, clock=lambda: cap.now)


def test_listen_only_by_default_never_sends(cfg):
    from dataclasses import replace
    from canest.config import Gateway as GatewayCfg
    # the default config: the request is not even among the messages
    cap = Capture()
    cap.now = 0.0
    g = make_gateway(cfg, cap)
    assert all(om.name != "CANEST_EXCITATION_REQ" for om in g.messages)
    # asking for it without actuation is an error
    bad = replace(cfg, model=cfg.model.model_copy(update={"gateway": GatewayCfg(
        enabled=True, listen_only=False, messages=["CANEST_EXCITATION_REQ"])}))
    with pytest.raises(GatewayError, match="actuation"):
        make_gateway(bad, cap)
    # actuation allowed but listen-only (closed_loop_config(actuation=False)): nothing goes out
    p, car = ramping(cfg)
    g = make_gateway(closed_loop_config(cfg, actuation=False), cap)
    for k in range(300, 400):
        cap.now = k * DT
        g.on_estimates(cap.now, [("excitation", p.step(cap.now, car.inputs(cap.now), car.upstream(cap.now)))])
    assert p.torque_front > 0 and cap.sent == []


def run_with_gateway(cfg, car_fn, ticks, req_msg, **over):
    """Step a planner on ``car_fn(k, car)``-modified signals, publish into a transmitting gateway;
    returns per tick (t, outputs, instant gates of the test's own evaluation) and the frames."""
    p = ExcitationPlanner(cfg, **over)
    car = Car(cfg, p)
    cap = Capture()
    g = make_gateway(closed_loop_config(cfg, actuation=True), cap)
    rows = []
    brake_req = []      # (t, the rear brake pressure the planner requested)
    for k in range(ticks):
        t = k * DT
        cap.now = t
        car_fn(k, car)
        u = car.inputs(t)
        # a brake hold's rear pressures may read up to the requests of the last 0.15 s
        allow = max((pb for tb, pb in brake_req if t - tb <= 0.15 + 1e-9), default=0.0)
        outs = p.step(t, u, car.upstream(t))
        g.on_estimates(t, [("excitation", outs)])
        o = {e.name: e.value for e in outs}
        brake_req.append((t, o["brake_req_rear_bar"]))
        rows.append((t, o, gates_fail(p.opt, u, allow), p.state))
    frames = [(t, req_msg.decode(d, decode_choices=False)) for t, d in cap.sent]
    return rows, frames


def gates_fail(o, u, rear_brake_allow=0.0):
    """The instantaneous gates, evaluated here from the thresholds (not by the planner); the rear
    brake pressures may exceed the limit by ``rear_brake_allow`` (a brake hold's request)."""
    fails = []
    roles = ["wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr", "yaw_rate",
             "steering_wheel_angle", "accel_x", "accel_y", "accel_pedal", "brake_pedal",
             "brake_pressure_fl", "brake_pressure_fr", "brake_pressure_rl", "brake_pressure_rr",
             "abs_active", "esc_active", "tcs_active", "em_torque_front", "em_torque_rear"]
    if not all(u.valid(r) and u.age(r) <= o.max_signal_age_s for r in roles if u.has(r)):
        return ["signals"]
    x = {r: u.get(r) for r in roles}
    v = sum(x[f"wheel_speed_{w}"] for w in ("fl", "fr", "rl", "rr")) * R / 4
    if not (o.min_speed_mps <= v <= o.max_speed_mps):
        fails.append("speed_window")
    if abs(x["steering_wheel_angle"]) > o.max_steering_wheel_angle_rad:
        fails.append("steering")
    if abs(x["yaw_rate"]) > o.max_yaw_rate_rad_s:
        fails.append("yaw_rate")
    if abs(x["accel_y"]) > o.max_lateral_accel_mps2:
        fails.append("lateral_accel")
    if x["accel_pedal"] > o.max_accel_pedal:
        fails.append("accel_pedal")
    if (x["brake_pedal"] >= 0.5 or max(x[f"brake_pressure_{w}"] for w in ("fl", "fr")) > o.max_brake_pressure_pa
            or max(x[f"brake_pressure_{w}"] for w in ("rl", "rr")) > o.max_brake_pressure_pa + rear_brake_allow):
        fails.append("brake")
    for f in ("abs_active", "esc_active", "tcs_active"):
        if x[f] >= 0.5:
            fails.append(f)
    return fails


#: perturbation → (role, value range for x in [0, 1]); flags take 0/1, "nan" a NaN
PERTURB = {
    "steering": ("steering_wheel_angle", (-0.5, 0.5)), "yaw": ("yaw_rate", (-0.2, 0.2)),
    "ay": ("accel_y", (-3.0, 3.0)), "pedal": ("accel_pedal", (0.0, 1.0)),
    "brake_p": ("brake_pressure_rl", (0.0, 3e5)), "wheel": ("wheel_speed_fr", (0.0, 100.0)),
    "ax": ("accel_x", (-4.0, 4.0)), "brake_pedal": ("brake_pedal", None),
    "abs": ("abs_active", None), "esc": ("esc_active", None), "tcs": ("tcs_active", None),
    "nan": ("yaw_rate", None),
}

@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(events=st.lists(st.tuples(st.integers(0, 799), st.integers(1, 150),
                                 st.sampled_from(sorted(PERTURB) + ["invalid", "stale"]),
                                 st.floats(0.0, 1.0)), max_size=4))
def test_property_no_active_request_while_a_gate_fails_and_abort_next_cycle(cfg, req_msg, events):
    # fast arming and cooldown so a 8 s trace holds several attempts
    over = dict(arm_s=0.3, cooldown_s=0.3, max_ramp_s=3.0, min_ramp_s=1.0, target_std_mu=0.03)

    def apply(k, car):
        car.over.clear()
        car.invalid.clear()
        car.aged.clear()
        for start, dur, kind, x in events:
            if not (start <= k < start + dur):
                continue
            if kind == "invalid":
                car.invalid.add("steering_wheel_angle")
            elif kind == "stale":
                car.aged.add("wheel_speed_rr")
            else:
                role, rng = PERTURB[kind]
                if rng is not None:
                    a, b = rng
                    car.over[role] = a + (b - a) * x
                elif kind == "nan":
                    car.over[role] = math.nan
                else:
                    car.over[role] = 1.0 if x >= 0.5 else 0.0

    rows, frames = run_with_gateway(cfg, apply, 800, req_msg, **over)
    cycle = 0.01
    fi = 0
    prev_state = IDLE
    for t, o, fails, state in rows:
        while fi < len(frames) and frames[fi][0] < t - 1e-9:
            fi += 1
        nxt = frames[fi] if fi < len(frames) else None
        if fails:
            assert o["req_active"] == 0.0 and o["torque_req_front_nm"] == 0.0 and o["torque_req_rear_nm"] == 0.0
            assert nxt is not None and nxt[0] <= t + cycle + 1e-9
            d = nxt[1]
            assert d["REQ_ACTIVE"] == 0 and d["TORQUE_REQ_FRONT_NM"] == 0.0 and d["TORQUE_REQ_REAR_NM"] == 0.0
        if state == ABORT and prev_state in (RAMP, DONE):
            assert nxt is not None and nxt[0] <= t + cycle + 1e-9
            d = nxt[1]
            assert d["REQ_ABORT"] == 1 and d["REQ_ACTIVE"] == 0 and d["TORQUE_REQ_FRONT_NM"] == 0.0
        prev_state = state
    # and the converse over the frames: an active frame only after ticks whose gates all held
    gate_ok = {round(t, 6): not fails for t, _o, fails, _s in rows}
    for t, d in frames:
        if d["REQ_ACTIVE"] == 1 or d["TORQUE_REQ_FRONT_NM"] != 0.0:
            assert gate_ok[round(t, 6)]
            assert d["REQ_ABORT"] == 0


def test_property_harness_sees_ramps(cfg, req_msg):
    """The trace the property test perturbs does ramp when nothing fails (the test can fail)."""
    over = dict(arm_s=0.3, cooldown_s=0.3, max_ramp_s=3.0, min_ramp_s=1.0, target_std_mu=0.03)
    rows, frames = run_with_gateway(cfg, lambda k, car: None, 800, req_msg, **over)
    active = [d for _t, d in frames if d["REQ_ACTIVE"] == 1]
    assert len(active) > 100 and max(d["TORQUE_REQ_FRONT_NM"] for d in active) > 50
    assert len(frames) == pytest.approx(800, abs=2)     # one EXCITATION_REQ per 10 ms cycle


def test_grade_gates(cfg):
    """A changing road grade blocks arming (mean pitch rate) and aborts a ramp (∫ pitch rate)."""
    p = ExcitationPlanner(cfg)
    car = Car(cfg, p)
    car.over["pitch_rate"] = 0.002          # a vertical curve: 2 % per 150 m at 15 m/s
    seen = []
    for k in range(400):
        o = car.step(k * DT)
        seen.append(p.blocked_by)
        assert o["req_state"] in (IDLE, ARMED) and o["torque_req_front_nm"] == 0.0
    assert "grade" in seen and p.attempts == []
    del car.over["pitch_rate"]              # the grade steadies: it arms and ramps again
    drive(car, 4.0, 7.0)
    assert p.state == RAMP
    p, car = ramping(cfg)
    car.over["pitch_rate"] = 0.004          # inside no entry gate while ramping: the integral aborts
    out = drive(car, 3.0, 5.0)
    assert p.abort_reason == "grade_change"
    t_abort = next(t for t, o in out if o["req_abort"] == 1.0)
    assert t_abort - 3.0 == pytest.approx(p.opt.max_grade_change_rad / 0.004, abs=0.03)


def test_steered_yaw_is_not_a_deviation(cfg):
    """Yaw the driver steers for (r = v δ / (L + K v²)) does not count as heading change or lateral
    deviation; the same yaw without the steering does."""
    p, car = ramping(cfg)
    r = 0.02
    sw = r * (p.vc.L + p.opt.understeer_gradient * V * V) * p.vc.i_s / V
    assert sw < p.opt.max_steering_wheel_angle_rad
    car.over.update({"yaw_rate": r, "steering_wheel_angle": sw})
    drive(car, 3.0, 5.0)
    assert p.state in (RAMP, DONE) and p.abort_reason == ""


def test_power_caps_the_plan(cfg):
    p = ExcitationPlanner(cfg)
    o, vc = p.opt, p.vc
    from canest.control.plan import torque_cap
    assert torque_cap(o, vc) == min(o.max_front_torque_nm, o.max_rear_torque_nm)
    fast = 30.0            # rear regeneration: 100 kW at 818 rad/s ≈ 122 N·m
    assert torque_cap(o, vc, fast) == pytest.approx(o.max_rear_power_w / (fast / vc.R * vc.i_r))
    assert plan_ramp(o, 1.0, 15 * 9600.0, 9600.0, vc, 100.0, v=12.0) is not None
    assert plan_ramp(o, 1.0, 15 * 9600.0, 9600.0, vc, 100.0, v=fast) is None
    assert plan_ramp(o, 0.3, 15 * 9600.0, 9600.0, vc, 100.0, v=fast) is not None


def test_a_car_without_both_motors_never_arms(cfg):
    p = ExcitationPlanner(cfg)
    car = Car(cfg, p)
    car.roles = [r for r in car.roles if r != "em_torque_rear"]
    assert not car.inputs(0.0).has("em_torque_rear")
    drive(car, 0.0, 4.0)
    assert p.state == IDLE and p.blocked_by == "signals"
