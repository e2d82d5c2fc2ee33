"""Brake gains per wheel against the synthetic car (eq. 3.26–3.28 with the gains free).

Where the pressure distribution varies (brake-by-wire: the four pressures modulated independently,
the front share with them) the data separates the four gains and they converge to the truth
within ±2σ. Where it cannot (one master-cylinder pressure on all four wheels: only Σ G_i p is
seen) the published std carries the split's and the asymmetry's uncertainty: the truth stays
inside ±2σ of every valid gain, the total torque is right, and nothing is valid and wrong.
"""
import numpy as np
import pytest

from est_physics import W, Car, Recorder, Sensors, simulate, vehicle_config

# the car's front:rear ratio is 1.76 against the prior's 2:1; left/right differ by 10 % and 12 %
CAR = dict(gain_f=3.0e-4, gain_r=1.7e-4, gain_lr=(0.05, -0.06))


def _braking_schedule(cycles: int, decel: float = 2.5):
    """To 20 m/s, then repeated brakings at ``decel`` m/s² (friction brakes beyond the regen)."""
    segs = [(4.0, 0.0, 0.0, 0.0), (10.0, 2.0, 0.0, 0.0)]
    for _ in range(cycles):
        segs += [(10.0 / decel, -decel, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0), (5.0, 2.0, 0.0, 0.0),
                 (2.0, 0.0, 0.0, 0.0)]
    return segs


_CACHE: dict = {}


def _drive(mode: str, model: str = "wheel", T: float = 150.0, rear_scale=None, decel=2.5):
    key = (mode, model, T, rear_scale, decel)
    if key not in _CACHE:
        from canest.estimators.brake_torque import BrakeTorqueEstimator
        from canest.estimators.inertial import InertialEstimator
        from canest.estimators.velocity import VelocityEstimator
        car = Car(brake_mode=mode, **CAR)
        sensors = Sensors(torque_scale_rear=rear_scale)
        d = simulate(T=T, seed=5, car=car, sensors=sensors,
                     schedule=_braking_schedule(int(T / 13) + 1, decel), lateral=False)
        vc = vehicle_config(car)
        ests = [VelocityEstimator(vc), InertialEstimator(vc), BrakeTorqueEstimator(vc, model=model)]
        _CACHE[key] = (d, Recorder(ests, len(d["t"])).run(d))
    return _CACHE[key]


def _checkpoints(rec, name, dt=0.01, every_s=30.0):
    """The last tick and one every 30 s after the gain first became valid."""
    v = rec.valid[name]
    if not v.any():
        return np.array([len(v) - 1])
    k0 = int(np.argmax(v))
    return np.unique(np.r_[np.arange(k0, len(v), int(every_s / dt)), len(v) - 1])


def _assert_valid_gains_cover_the_truth(rec, truth, label) -> int:
    """Every valid gain at the checkpoints holds the truth within 2σ; returns how many were."""
    n_valid = 0
    for i, w in enumerate(W):
        name = f"brake_gain_{w}"
        for kk in _checkpoints(rec, name):
            if rec.valid[name][kk]:
                n_valid += 1
                err = rec.value[name][kk] - truth[i]
                assert abs(err) < 2 * rec.std[name][kk], (label, w, kk, err / truth[i])
    return n_valid


def test_gains_converge_per_wheel_where_the_pressures_separate_them():
    d, rec = _drive("per_wheel")
    truth = d["truth"]["brake_gains"]
    k = len(d["t"]) - 1
    for i, w in enumerate(W):
        name = f"brake_gain_{w}"
        g, s = rec.value[name][k], rec.std[name][k]
        assert rec.valid[name][k], w
        assert abs(g - truth[i]) < 2 * s, (w, g, truth[i], s)
        # learnt (the prior is ±60 %); what stays is mostly the motors' torque scale (consider)
        assert s < 0.1 * truth[i], (w, s / truth[i])
        for kk in _checkpoints(rec, name)[1:]:
            if rec.valid[name][kk]:
                assert abs(rec.value[name][kk] - truth[i]) < 2 * rec.std[name][kk], (w, kk)
    # the asymmetry itself is resolved: left minus right has the true sign on both axles
    assert rec.value["brake_gain_fl"][k] > rec.value["brake_gain_fr"][k]
    assert rec.value["brake_gain_rl"][k] < rec.value["brake_gain_rr"][k]


@pytest.mark.parametrize("model", ["wheel", "axle", "ratio"])
def test_equal_pressures_publish_the_split_uncertainty(model):
    d, rec = _drive("equal", model)
    truth = d["truth"]["brake_gains"]
    p = np.stack([d["sig"][f"brake_pressure_{w}"] for w in W], axis=1)
    k = len(d["t"]) - 1
    assert _assert_valid_gains_cover_the_truth(rec, truth, model) > 0   # the front gains are valid
    for i, w in enumerate(W):
        # the split is not in the data: the std stays at least the prior's share of it
        assert rec.std[f"brake_gain_{w}"][k] > 0.03 * truth[i], (model, w)
    # the total brake torque is identified
    g = np.array([rec.value[f"brake_gain_{w}"][k] for w in W])
    braking = p.sum(axis=1) > 5e5
    assert abs((p[braking] @ g).sum() / (p[braking] @ truth).sum() - 1) < 0.04


def test_equal_pressures_leave_the_split_at_the_prior():
    """Only Σ G_i p is seen: the rear:front ratio of the estimates is the prior's (2:1) within
    its std while the data-separating drive learns the true 1.76."""
    d, rec = _drive("equal")
    k = len(d["t"]) - 1
    front = rec.value["brake_gain_fl"][k] + rec.value["brake_gain_fr"][k]
    rear = rec.value["brake_gain_rl"][k] + rec.value["brake_gain_rr"][k]
    assert front / rear == pytest.approx(2.0, rel=0.03)
    d2, rec2 = _drive("per_wheel")
    front2 = rec2.value["brake_gain_fl"][k] + rec2.value["brake_gain_fr"][k]
    rear2 = rec2.value["brake_gain_rl"][k] + rec2.value["brake_gain_rr"][k]
    assert front2 / rear2 == pytest.approx(3.0 / 1.7, rel=0.05)
    assert rec2.std["brake_gain_rl"][k] < 0.5 * rec.std["brake_gain_rl"][k]


def test_a_motor_torque_scale_error_stays_inside_the_gains_std():
    """The rear motor reports its torque 5 % high (the front one 2 %) and the brakings are gentle
    (1.6 m/s², three quarters of it regenerative): eq. 3.26's brake force is a small difference
    of the regenerative force and m a, so the gains learn the scale error; their std carries it
    (a consider parameter per motor), and every valid gain holds the truth within 2σ."""
    d, rec = _drive("equal", rear_scale=1.05, decel=1.6)
    assert _assert_valid_gains_cover_the_truth(rec, d["truth"]["brake_gains"], "scale") > 0


def test_consider_sensitivity_is_the_estimates_derivative():
    """RLS is linear in y: a bias φᵀκ added to every y moves θ̂ by exactly S κ."""
    from canest.estimators.rls import RecursiveLeastSquares

    rng = np.random.default_rng(4)
    a = RecursiveLeastSquares([1.0, 2.0], [4.0, 4.0], lam=0.98, r=0.1, n_consider=2)
    b = RecursiveLeastSquares([1.0, 2.0], [4.0, 4.0], lam=0.98, r=0.1, n_consider=2)
    kappa = np.array([0.3, -0.2])
    for _ in range(200):
        h = rng.normal(size=2)
        phi = rng.normal(size=2)
        y = float(h @ [1.5, -0.5]) + rng.normal(0, 0.3)
        a.update(h, y, phi=phi)
        b.update(h, y + float(phi @ kappa), phi=phi)
    assert np.allclose(b.theta - a.theta, a.S @ kappa, rtol=1e-9, atol=1e-12)
    assert np.allclose(a.consider_cov([0.3, 0.2]), (a.S * [0.3, 0.2]) @ (a.S * [0.3, 0.2]).T)
