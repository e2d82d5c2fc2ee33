"""Property tests of the TX safety layer (hypothesis): whatever is attempted and whatever the
estimators produce, nothing outside the whitelist and no rate above the limit is ever sent, and
nothing at all in listen-only mode or without the global enable."""
import math

from hypothesis import HealthCheck, given, settings, strategies as st

from canest.estimators.base import Estimate
from canest.gateway import Gateway, SafeTx, TxRule, TxSafety, build_outputs
from canest.gateway.encoder import estimate_valid_bits

from gateway_helpers import counter_of, e2e_ok, output_db

DB = output_db()
OUTPUTS = build_outputs(DB)
NAMES = [n for n in OUTPUTS if n != "CANEST_EXCITATION_REQ"]
EST_NAMES = sorted({s.estimate for om in OUTPUTS.values() for s in om.values})


def check_rates(sent, rules):
    """Every sent (t, id) is whitelisted; gaps ≥ min interval; ≤ max_burst in any cycle window."""
    by_id = {}
    for t, fid in sent:
        assert fid in rules
        by_id.setdefault(fid, []).append(t)
    for fid, ts in by_id.items():
        r = rules[fid]
        assert all(b - a >= r.min_interval_s - 1e-12 for a, b in zip(ts, ts[1:]))
        for i in range(len(ts)):
            j = i
            while j < len(ts) and ts[j] - ts[i] < r.window_s:
                j += 1
            assert j - i <= r.max_burst


rule_st = st.builds(lambda fid, ext, ln, mi, burst: TxRule(fid, ext, ln, mi, max(mi, 0.001) * 2, burst),
                    st.integers(0, 0x7FF), st.booleans(), st.integers(0, 8),
                    st.floats(0.0005, 0.2), st.integers(1, 4))
attempt_st = st.tuples(st.integers(0, 0x7FF), st.booleans(), st.integers(0, 8),
                       st.floats(0.0, 0.05), st.booleans(), st.booleans())


@settings(max_examples=300, deadline=None)
@given(rules=st.lists(rule_st, min_size=0, max_size=5, unique_by=lambda r: r.frame_id),
       attempts=st.lists(attempt_st, max_size=200), enabled=st.booleans(), listen_only=st.booleans())
def test_safety_never_passes_a_forbidden_frame(rules, attempts, enabled, listen_only):
    rules = {r.frame_id: r for r in rules}
    ids = list(rules)
    clock = [0.0]
    s = TxSafety(rules, enabled=enabled, listen_only=listen_only, clock=lambda: clock[0])
    sent = []
    for k, (fid, ext, ln, dt, remote, pick_rule) in enumerate(attempts):
        clock[0] += dt
        if pick_rule and ids:  # half the attempts aim at whitelisted IDs, with their own shape
            r = rules[ids[k % len(ids)]]
            fid, ext, ln = r.frame_id, r.is_extended, r.length
        if s.check(fid, ext, bytes(ln), is_remote=remote) is None:
            r = rules[fid]
            assert (ext, ln, remote) == (r.is_extended, r.length, False)
            sent.append((clock[0], fid))
    if not enabled or listen_only:
        assert sent == []
    check_rates(sent, rules)
    assert s.allowed == len(sent)


class Bus:
    def __init__(self, clock):
        self.clock, self.sent = clock, []

    def send(self, msg, timeout=None):
        self.sent.append((self.clock[0], msg))


finite = st.floats(-1e6, 1e6, allow_nan=False)
value_st = st.one_of(finite, st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1900.0, 2e-4]))
est_st = st.builds(lambda n, v, sd, ok: Estimate(n, v, sd, ok, 0.0, "h"),
                   st.one_of(st.sampled_from(EST_NAMES), st.text(min_size=1, max_size=8)),
                   value_st, value_st, st.booleans())
step_st = st.tuples(st.floats(0.0, 0.2), st.lists(est_st, max_size=12))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(enabled_names=st.lists(st.sampled_from(NAMES), min_size=1, max_size=6, unique=True),
       steps=st.lists(step_st, min_size=1, max_size=80))
def test_gateway_output_is_whitelisted_rate_limited_and_honest(enabled_names, steps):
    clock = [0.0]
    rules = {OUTPUTS[n].frame_id: TxRule(OUTPUTS[n].frame_id, False, 8, 0.5 * OUTPUTS[n].cycle_s,
                                         OUTPUTS[n].cycle_s, 2) for n in enabled_names}
    bus = Bus(clock)
    safety = TxSafety(rules, enabled=True, listen_only=False, clock=lambda: clock[0])
    gw = Gateway(OUTPUTS, SafeTx(bus, safety), enabled_names, clock=lambda: clock[0])
    latest, received = {}, {}
    for dt, ests in steps:
        clock[0] += dt
        # what a valid bit on the bus may stand for: the estimate at the time of sending
        n_before = len(bus.sent)
        for e in ests:
            latest[e.name], received[e.name] = e, clock[0]
        gw.publish(ests)
        gw.service()
        for t, msg in bus.sent[n_before:]:
            om = next(o for o in OUTPUTS.values() if o.frame_id == msg.arbitration_id)
            dec = DB.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
            for name, bit in estimate_valid_bits(om, dec).items():
                if bit:
                    e = latest[name]
                    assert e.valid and math.isfinite(e.value) and t - received[name] <= 5 * om.cycle_s
    check_rates([(t, m.arbitration_id) for t, m in bus.sent], rules)
    last_counter = {}
    for _t, m in bus.sent:
        assert e2e_ok(m.arbitration_id, m.data) and not m.is_extended_id and len(m.data) == 8
        c = counter_of(DB, m.arbitration_id, m.data)
        if m.arbitration_id in last_counter:
            assert c == (last_counter[m.arbitration_id] + 1) % 16
        last_counter[m.arbitration_id] = c
