"""The excitation planner's kernels (canest.kernels.planner, planner_gates): compiled and as
Python bit for bit over a real recording's ticks and over ramps that run to their end; the gates
against hand-built situations, judged from the thresholds; the layout against the gates' names."""
from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path

import numpy as np
import pytest

from canest.control import gates as G
from canest.control.planner import ABORT, DONE, RAMP, ExcitationPlanner
from canest.estimators.base import Estimate, TickInputs
from canest.kernels import fp, jit, planner as K, planner_gates as PG, planner_layout as L

ROOT = Path(__file__).resolve().parents[1]
MODULES = (K, PG, fp)


def _kernels():
    return [k for m in MODULES for k in vars(m).values() if isinstance(k, jit.Kernel)]


@contextlib.contextmanager
def mode(compiled: bool):
    """Every kernel of the planner's tick runs compiled, or as its Python function."""
    ks = _kernels()
    saved = [k._fn for k in ks]
    for k in ks:
        fn = k.compiled() if compiled else k.py
        if fn is None:
            pytest.fail(f"numba cannot compile {k.__name__}")
        k._fn = fn
    try:
        yield
    finally:
        for k, fn in zip(ks, saved):
            k._fn = fn


@contextlib.contextmanager
def jit_env(value: str):
    old = os.environ.get("CANEST_JIT")
    os.environ["CANEST_JIT"] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("CANEST_JIT")
        else:
            os.environ["CANEST_JIT"] = old


def make(cfg, lists: bool = False, **over) -> ExcitationPlanner:
    """A planner on arrays (what a compiled kernel takes), or on lists (``CANEST_JIT=off``)."""
    with jit_env("off" if lists else "auto"):
        return ExcitationPlanner(cfg, **over)


@pytest.fixture(scope="module")
def cfg():
    from canest.config import load_config
    return load_config(ROOT / "config" / "demo-ev.toml")


def recording_ticks(loaded, name: str):
    """The planner's (t, inputs, upstream estimates) of every tick of a shipped recording, as
    ``canest replay`` builds the inputs and the chain before it computes the estimates."""
    from canest.estimators.chain import EstimatorChain, default_estimators
    from recorded_ticks import decoded_recording

    T, store = decoded_recording(loaded, name)
    chain = EstimatorChain(default_estimators(loaded))
    cols = {r: store.sample(r, T) for r in chain.roles if r in loaded.roles}
    planner = next(e for e in chain.estimators if isinstance(e, ExcitationPlanner))
    seen = []
    step = planner.step
    planner.step = lambda t, u, up: (seen.append((t, u, dict(up))), step(t, u, up))[1]
    for i, t in enumerate(T):
        u = TickInputs(float(t), {r: float(c[0][i]) for r, c in cols.items()},
                       {r: bool(c[1][i]) for r, c in cols.items()},
                       {r: float(c[2][i]) for r, c in cols.items()})
        chain.step(float(t), u)
    return seen


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal, NaN where NaN, and the same sign of every zero."""
    fin = ~np.isnan(a)
    return (np.array_equal(a, b, equal_nan=True)
            and np.array_equal(np.signbit(a[fin]), np.signbit(b[fin])))


def _run(loaded, ticks, compiled: bool, lists: bool = False):
    p = make(loaded, lists)
    outs, states = [], []
    with mode(compiled):
        for t, u, up in ticks:
            outs.append([e.value for e in p.step(t, u, up)])
            states.append(list(p._sf))
    return p, np.array(outs), np.array(states)


@pytest.mark.parametrize("name", ["excitation_dry", "mixed_light"])
def test_compiled_tick_is_the_python_tick_over_a_real_recording(cfg, name):
    """Every tick of a shipped recording (arming, a ramp, its abort, cooldowns): the outputs
    and the whole state after each tick, compiled and as Python (on arrays, and on the lists of
    ``CANEST_JIT=off``), bit for bit, and the attempts the same."""
    ticks = recording_ticks(cfg, name)
    py, py_out, py_sf = _run(cfg, ticks, compiled=False)
    c, c_out, c_sf = _run(cfg, ticks, compiled=True)
    pl, pl_out, pl_sf = _run(cfg, ticks, compiled=False, lists=True)
    assert isinstance(pl._sf, list) and isinstance(py._sf, np.ndarray)
    assert _same_bits(c_out, py_out) and _same_bits(c_sf, py_sf)
    assert _same_bits(pl_out, py_out) and _same_bits(pl_sf, py_sf)
    assert all(type(e.value) is float for e in pl._out)      # 3.0, not 3: the same JSON
    assert c.summary() == py.summary() == pl.summary() and c.attempts == py.attempts
    states = set(py_out[:, L.OUTPUTS.index("req_state")].tolist())
    assert {RAMP, ABORT} <= states and py.attempts           # the recording ramped


class Cruise:
    """A straight cruise whose motors and rear brakes follow the planner's request, with
    ``over`` setting signals per tick."""

    def __init__(self, cfg, p, v=15.0):
        self.roles, self.p, self.v = list(cfg.roles), p, v
        self.over: dict[str, float] = {}

    def tick(self, t):
        R = self.p.vc.R
        vals = {r: 0.0 for r in self.roles}
        for w in ("fl", "fr", "rl", "rr"):
            vals[f"wheel_speed_{w}"] = self.v / R
        vals["em_torque_front"] = 20.0 + self.p.torque_front
        vals["em_torque_rear"] = 30.0 + self.p.torque_rear
        vals["brake_pressure_rl"] = vals["brake_pressure_rr"] = self.p.brake_rear_pa
        vals.update(self.over)
        u = TickInputs(t, vals, {r: True for r in self.roles}, {r: 0.01 for r in self.roles})
        up = {"vx_mps": Estimate("vx_mps", self.v, 0.05, True, t),
              "fz_fl_n": Estimate("fz_fl_n", 4800.0, 100.0, True, t),
              "fz_fr_n": Estimate("fz_fr_n", 4800.0, 100.0, True, t)}
        return u, up


def _scenario(cfg, compiled, v, script, lists=False):
    p = make(cfg, lists, cooldown_s=0.5)
    car = Cruise(cfg, p, v)
    out = []
    with mode(compiled):
        for k in range(900):
            t = 0.01 * k
            script(k, car)
            u, up = car.tick(t)
            out.append([e.value for e in p.step(t, u, up)] + list(p._sf))
    return p, np.array(out)


SCENARIOS = {
    # a brake hold (regeneration cannot hold at 15 m/s) to the peak torque, ramp down, again
    "brake_hold_to_done": (15.0, lambda k, car: None),
    # regeneration holds at 9 m/s; the front wheels' slip rises to the TCS margin
    "tcs_margin": (9.0, lambda k, car: car.over.update(
        {"wheel_speed_fl": 9.0 * (1 + max(0, k - 230) * 0.002) / 0.33})),
    # the driver steers in mid-ramp, then a grade change
    "aborts": (9.0, lambda k, car: car.over.update(
        {"steering_wheel_angle": 0.2 if 240 <= k < 250 else 0.0,
         "pitch_rate": 0.004 if k >= 600 else 0.0})),
}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_compiled_tick_is_the_python_tick_through_ramps(cfg, name):
    """Ramps that run to their end (peak torque, a brake hold, the TCS margin, aborts):
    compiled and as Python bit for bit, tick by tick, state included."""
    v, script = SCENARIOS[name]
    py, a = _scenario(cfg, False, v, script)
    c, b = _scenario(cfg, True, v, script)
    pl, d = _scenario(cfg, False, v, script, lists=True)
    assert _same_bits(b, a) and c.attempts == py.attempts
    assert _same_bits(d, a) and pl.attempts == py.attempts
    assert py.attempts and all(att["t_ramp"] is not None for att in py.attempts)
    ends = {(att["outcome"], att["end"], att["reason"]) for att in py.attempts}
    if name == "brake_hold_to_done":
        assert py.plan.hold == "brake" and ("done", "peak_torque", "") in ends
        assert a[:, L.OUTPUTS.index("brake_req_rear_bar")].max() > 1e5
    elif name == "tcs_margin":
        assert py.plan.hold == "regen" and ("done", "tcs_margin", "") in ends
    else:
        assert {r for _, _, r in ends} >= {"steering", "grade_change"}
    assert DONE in set(a[:, 3].tolist()) or name == "aborts"


# ---- the gates against hand-built situations (judged from the thresholds) -----------------------
@pytest.fixture(scope="module")
def planner(cfg):
    return make(cfg)


def _inputs(over=None, absent=(), invalid=(), stale=()):
    """A straight cruise at 15 m/s with every role mapped, valid and fresh, then changed."""
    x = np.zeros(L.N_IN)
    x[[L.WS_FL, L.WS_FR, L.WS_RL, L.WS_RR]] = 15.0 / 0.33
    x[L.EM_FRONT], x[L.EM_REAR] = 20.0, 30.0
    for role, v in (over or {}).items():
        x[L.ROLES.index(role)] = v
    ok = np.ones(L.N_IN, np.int8)
    age = np.full(L.N_IN, 0.01)
    for role in invalid:
        ok[L.ROLES.index(role)] = 0
    for role in absent:
        ok[L.ROLES.index(role)] = -1
    for role in stale:
        age[L.ROLES.index(role)] = 0.5
    return x, ok, age


CASES = [
    ({}, (), (), (), set()),
    ({"steering_wheel_angle": 0.09}, (), (), (), {"steering"}),
    ({"steering_wheel_angle": -0.07}, (), (), (), set()),
    ({"yaw_rate": 0.031}, (), (), (), {"yaw_rate"}),
    ({"accel_y": -0.7}, (), (), (), {"lateral_accel"}),
    ({"accel_pedal": 0.41}, (), (), (), {"accel_pedal"}),
    ({"brake_pressure_fr": 1.01e5}, (), (), (), {"brake"}),
    ({"brake_pedal": 0.6}, (), (), (), {"brake"}),
    ({"abs_active": 1.0, "tcs_active": 1.0}, (), (), (), {"abs", "tcs"}),
    ({f"wheel_speed_{w}": 23.0 / 0.33 for w in ("fl", "fr", "rl", "rr")}, (), (), (),
     {"speed_window"}),
    ({}, (), ("yaw_rate",), (), {"signals", "yaw_rate"}),
    ({}, (), (), ("wheel_speed_rl",), {"signals"}),
    ({}, (), (), ("brake_pressure_fl",), {"signals"}),           # an optional input, mapped
    ({}, ("em_torque_rear",), (), (), {"signals"}),               # no rear motor: never arms
    ({}, ("pitch_rate", "accel_pedal", "brake_pedal", "abs_active", "brake_pressure"), (), (),
     set()),                                                      # not mapped: not checked
    ({"esc_active": math.nan}, (), (), (), {"esc"}),
]


@pytest.mark.parametrize("compiled", [False, True], ids=["python", "compiled"])
@pytest.mark.parametrize("over,absent,invalid,stale,failing", CASES)
def test_instant_gates_of_hand_built_situations(planner, compiled, over, absent, invalid, stale,
                                                failing):
    g = np.full(L.N_GATES, -1, np.int8)
    x, ok, age = _inputs(over, absent, invalid, stale)
    with mode(compiled):
        PG.instant_gates(g, x, ok, age, planner._prm)
    got = {L.GATES[i] for i in range(L.N_GATES) if g[i] == 0}
    assert got == failing
    assert {L.GATES[i] for i in range(L.N_GATES) if g[i] == 1} == set(G.INSTANT_GATES) - failing


@pytest.mark.parametrize("compiled", [False, True], ids=["python", "compiled"])
def test_trusted_brake_allowance_tcs_and_yaw_reference(planner, compiled):
    p, vc = planner._prm, planner.vc
    up = np.tile([math.nan, -1.0, math.nan], len(L.UPSTREAM))
    with mode(compiled):
        x, ok, _ = _inputs()
        assert PG.trusted(x, ok, up, p)
        # a front torque whose wheel force exceeds 2.5 × the wheel's static load: not a measurement
        static = 0.5 * vc.m * vc.g * (vc.L - vc.l_f) / vc.L
        tq = 2.5 * static * 2.0 * vc.R / vc.i_f
        assert PG.trusted(*_inputs({"em_torque_front": 0.99 * tq})[:2], up, p)
        assert not PG.trusted(*_inputs({"em_torque_front": -1.01 * tq})[:2], up, p)
        # a wheel the velocity estimator distrusts while v̂ is valid
        up[L.UP_VX:L.UP_VX + 3] = 15.0, 1.0, 0.0
        up[L.UP_SLIP_FL + 3 * 2:L.UP_SLIP_FL + 3 * 3] = 0.0, 0.0, 0.0
        assert not PG.trusted(x, ok, up, p)
        up[L.UP_VX + 1] = 0.0
        assert PG.trusted(x, ok, up, p)
        # a brake hold allows the rear lines (and a single line pressure) its requests
        lim = planner.opt.max_brake_pressure_pa
        x, ok, _ = _inputs({"brake_pressure_rl": lim + 20e5, "brake_pressure": lim + 20e5})
        assert not PG.brakes_small(x, ok, lim, 0.0)
        assert PG.brakes_small(x, ok, lim, 20e5)
        x, ok, _ = _inputs({"brake_pressure_fl": lim + 1.0})
        assert not PG.brakes_small(x, ok, lim, 20e5)
        # the TCS margin: a slip rising at 0.2 /s reaches the threshold slip_lead_s early
        o = planner.opt
        thr = max(o.tcs_slip_threshold, o.tcs_min_slip_speed_mps / 15.0) - o.tcs_slip_margin
        h = np.zeros(2 * L.SLIP_CAP)

        def near(last):
            for i in range(10):
                h[2 * i], h[2 * i + 1] = 0.01 * i, last - 0.2 * 0.01 * (9 - i)
            return PG.tcs_near(h, 10, 15.0, p)
        lead = 0.2 * o.slip_lead_s
        assert near(thr - lead + 1e-4) and not near(thr - lead - 1e-4)
        h[:] = 0.0
        h[1::2] = math.nan
        assert not PG.tcs_near(h, 10, 15.0, p)        # no finite slip: cannot tell
        # the yaw rate the steering asks for
        x, ok, _ = _inputs({"steering_wheel_angle": 0.05})
        r = PG.yaw_ref(x, ok, 15.0, p)
        assert r == pytest.approx(15.0 * 0.05 / vc.i_s / (vc.L + o.understeer_gradient * 225.0),
                                  rel=1e-12)
        assert math.isnan(PG.yaw_ref(*_inputs(invalid=("steering_wheel_angle",))[:2], 15.0, p))


def test_layout_names_the_gates_roles_and_codes(planner):
    assert L.ROLES[:L.N_REQUIRED] == G.REQUIRED
    assert L.ROLES[L.N_REQUIRED:L.N_CHECKED] == G.CHECKED_IF_MAPPED
    assert L.ROLES == planner.inputs + planner.optional_inputs
    assert tuple(L.GATES[k] for k in L.ENTRY) == G.ENTRY_GATES
    assert tuple(L.GATES[k] for k in L.ABORTS[:len(G.INSTANT_GATES)]) == G.INSTANT_GATES
    for i, name in enumerate(L.GATES):
        assert L.GATE_CODES[i] == G.ABORT_CODES.get(name, 0)
    assert L.OPTION_KEYS == tuple(k for k in L.OPTION_KEYS if hasattr(planner.opt, k))
    assert planner._prm[L.SLIP_LEAD_S] == planner.opt.slip_lead_s
    assert planner._prm[L.HALF_TICKS] == 50.0 and planner._prm[L.VEH_R] == planner.vc.R


def test_brake_requests_keep_their_last_rows_when_full(planner):
    """More brake requests within 0.15 s than the list holds (ticks far denser than the tick
    rate): the oldest go, the latest stay in order."""
    for compiled in (False, True):
        sf, hist, _, _ = L.new_state(planner.tick_hz)
        sf[L.PLAN_BRAKE], sf[L.PLAN_GAIN], sf[L.T_PREV_OK] = 1.0, 1.2e-4, 1.0
        cap = L.brake_cap(planner.tick_hz)
        with mode(compiled):
            for k in range(cap + 5):
                sf[L.T_PREV] = 1e-4 * k
                K.request(sf, hist, planner._prm, 10.0 + k)
        rows = hist[2 * L.SLIP_CAP:].reshape(-1, 2)
        assert sf[L.BRAKE_N] == cap
        assert rows[0, 0] == pytest.approx(5e-4) and rows[-1, 0] == pytest.approx(1e-4 * (cap + 4))
