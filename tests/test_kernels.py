"""canest's kernels (canest.kernels): the Kalman equations against filterpy's filter and their
own definitions, and the compiled kernels against the same functions run as Python."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings, strategies as st

from canest.kernels import jit, kalman

RTOL = 1e-9


def _spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + 0.1 * np.eye(n))


def _problem(rng, n_z):
    x = rng.normal(size=(4, 1))
    P = _spd(rng, 4)
    F = np.eye(4) + 0.01 * rng.normal(size=(4, 4))
    Q = _spd(rng, 4, 1e-3)
    B = rng.normal(size=(4, 1))
    u = rng.normal(size=(1, 1))
    H = rng.normal(size=(n_z, 4))
    R = np.diag(rng.uniform(1e-3, 1.0, n_z))
    z = H @ x + rng.normal(size=(n_z, 1))
    return x, P, F, Q, B, u, z, R, H


@pytest.mark.parametrize("n_z", [1, 2, 4])
def test_predict_and_update_are_filterpys_bit_for_bit(n_z):
    """With no state considered the kernels are filterpy's KalmanFilter.predict and .update
    (Joseph form): the same arithmetic, the same bits."""
    rng = np.random.default_rng(n_z)
    kf = KalmanFilter(dim_x=4, dim_z=n_z)
    x, P = None, None
    for step in range(50):
        if step == 0:
            x, P, F, Q, B, u, z, R, H = _problem(rng, n_z)
            kf.x, kf.P = x.copy(), P.copy()
        else:
            _, _, F, Q, B, u, z, R, H = _problem(rng, n_z)
        kf.predict(u=u, B=B, F=F, Q=Q)
        kalman.predict.py(x, P, F, Q, B, u)
        kf.update(z, R=R, H=H)
        kalman.consider_update.py(x, P, z, R, H, 4)
        assert x.tobytes() == kf.x.tobytes() and P.tobytes() == kf.P.tobytes(), step


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 4), st.integers(0, 4))
def test_consider_update_keeps_considered_states_and_is_the_covariance_of_its_gain(seed, n_z, c):
    """States c.. do not move; P is the error covariance of the gain actually used,
    P − K H P − P Hᵀ Kᵀ + K S Kᵀ (which is the Joseph form for any gain), and symmetric."""
    rng = np.random.default_rng(seed)
    x, P, _, _, _, _, z, R, H = _problem(rng, n_z)
    x0, P0 = x.copy(), P.copy()
    kalman.consider_update.py(x, P, z, R, H, c)
    assert np.array_equal(x[c:], x0[c:])
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    K[c:] = 0.0
    expect = P0 - K @ H @ P0 - P0 @ H.T @ K.T + K @ S @ K.T
    assert np.allclose(P, expect, rtol=1e-8, atol=1e-10)
    assert np.allclose(x, x0 + K @ (z - H @ x0), rtol=1e-8, atol=1e-10)
    if c == 4:    # the optimal gain: the covariance cannot grow
        assert np.all(np.linalg.eigvalsh(P0 - P) > -1e-9)


def _run(fn, args):
    args = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    fn(*args)
    return [a for a in args if isinstance(a, np.ndarray)]


def _agree(a, b):
    for p, q in zip(a, b):
        assert np.allclose(p, q, rtol=RTOL, atol=1e-300), np.max(np.abs(p - q))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 4), st.integers(0, 4))
def test_compiled_kernels_agree_with_python(seed, n_z, c):
    """The compiled kernels and the same functions run as Python, to 1e-9 relative."""
    rng = np.random.default_rng(seed)
    x, P, F, Q, B, u, z, R, H = _problem(rng, n_z)
    for k, args in ((kalman.predict, (x, P, F, Q, B, u)),
                    (kalman.consider_update, (x, P, z, R, H, c)),
                    (kalman.set_variance, (P, int(rng.integers(0, 4)), float(rng.uniform(0, 2)))),
                    (kalman.keep_psd, (P - float(rng.uniform(0, 3)) * np.eye(4), 1e-12))):
        _agree(_run(k.compiled(), args), _run(k.py, args))


_cov_entries = st.floats(-1e12, 1e12) | st.sampled_from([math.nan, math.inf, -math.inf])


@given(st.lists(_cov_entries, min_size=9, max_size=9))
def test_keep_psd_gives_a_covariance_and_keeps_a_valid_one(vals):
    """Any 3×3 matrix of entries up to 1e12 in size (a velocity filter's covariance is far
    smaller) or non-finite comes out symmetric and positive semi-definite — compiled and as
    Python; a symmetric positive definite one comes out unchanged, bit for bit."""
    for fn in (kalman.keep_psd.py, kalman.keep_psd.compiled()):
        a = np.array(vals, dtype=float).reshape(3, 3)
        fn(a, 1e-12)
        assert np.isfinite(a).all() and np.array_equal(a, a.T)
        assert np.linalg.eigvalsh(a).min() >= -1e-9 * max(1.0, float(np.abs(a).max()))
        L = np.tril(np.clip(np.nan_to_num(np.array(vals, dtype=float).reshape(3, 3)), -1e3, 1e3))
        good = L @ L.T + np.eye(3)
        good = np.triu(good) + np.triu(good, 1).T        # exactly symmetric
        kept = good.copy()
        fn(kept, 1e-12)
        assert kept.tobytes() == good.tobytes()


def test_set_variance_keeps_the_correlations():
    rng = np.random.default_rng(7)
    P = _spd(rng, 4)
    corr = P / np.sqrt(np.outer(np.diag(P), np.diag(P)))
    for fn in (kalman.set_variance.py, kalman.set_variance.compiled()):
        Q = P.copy()
        fn(Q, 2, 0.25)
        assert Q[2, 2] == 0.25
        assert np.allclose(Q / np.sqrt(np.outer(np.diag(Q), np.diag(Q))), corr, rtol=1e-12)


def _mode_probe(mode: str) -> list[str]:
    code = ("import numpy as np, sys\n"
            "from canest.kernels import jit, kalman\n"
            "P = np.eye(2)\n"
            "for i in range(3000):\n"
            "    kalman.set_variance(P, 0, 1.0 + i % 3)\n"
            "print(kalman.set_variance.is_compiled, 'numba' in sys.modules)\n"
            "print(jit.use_compiled())\n"
            "kalman.set_variance(P, 0, 2.0)\n"
            "print(kalman.set_variance.is_compiled, 'numba' in sys.modules)\n")
    env = dict(os.environ, CANEST_JIT=mode)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout
    return out.split("\n")[:-1]


def test_jit_modes():
    """auto: Python (numba not even imported) however often a kernel is called, compiled once
    the process asks for it; on: compiled at once; off: never compiled, never imported."""
    assert _mode_probe("auto") == ["False False", "True", "True True"]
    assert _mode_probe("on") == ["True True", "True", "True True"]
    assert _mode_probe("off") == ["False False", "False", "False False"]


def test_a_long_replay_switches_to_compiled_kernels_between_chunks(tmp_path):
    """canest replay: Python for the first AUTO_TICKS ticks, compiled from then on (replay
    steps the chain in blocks: velocity's block kernel is what runs)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = ("import sys\n"
            "from canest.cli import main\n"
            "from canest.kernels import velocity\n"
            "rc = main(sys.argv[1:])\n"
            "print(rc, velocity.step_block.is_compiled)\n")
    out = {}
    for name, frames in (("short", 20000), ("long", None)):
        args = [sys.executable, "-c", code, "replay",
                os.path.join(root, "recordings", "mixed_light.log.gz"), "-c",
                os.path.join(root, "config", "demo-ev.toml"), "--no-progress",
                "--summary", str(tmp_path / f"{name}.json")]
        if frames:   # the first 26 s: fewer ticks than AUTO_TICKS
            import gzip
            with gzip.open(args[4], "rt") as f:
                head = [next(f) for _ in range(frames)]
            (tmp_path / "short.log").write_text("".join(head))
            args[4] = str(tmp_path / "short.log")
        env = dict(os.environ, CANEST_JIT="auto")
        p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=900)
        assert p.returncode == 0, p.stderr
        out[name] = p.stdout.split()[-2:]
    assert out == {"short": ["0", "False"], "long": ["0", "True"]}


def test_a_wrong_jit_mode_is_an_error(monkeypatch):
    monkeypatch.setenv("CANEST_JIT", "fast")
    with pytest.raises(ValueError, match="CANEST_JIT='fast'"):
        jit.mode()


MDWE_PROBE = """
import ctypes, sys
if ctypes.CDLL(None, use_errno=True).prctl(65, 1, 0, 0, 0) != 0:   # PR_SET_MDWE, REFUSE_EXEC_GAIN
    sys.exit(77)
from canest.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("mode", ["on", "off"])
def test_replay_where_memory_may_not_be_executable(tmp_path, mode):
    """Under the kernel's memory-deny-write-execute (what systemd's MemoryDenyWriteExecute=yes
    asks for): the kernels and the candump scanner run as Python — told by one warning where
    CANEST_JIT did not say so — and the replay completes."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, CANEST_JIT=mode)
    summary = tmp_path / "s.json"
    p = subprocess.run([sys.executable, "-c", MDWE_PROBE, "replay",
                        os.path.join(root, "recordings", "coast_down.log.gz"), "-c",
                        os.path.join(root, "config", "demo-ev.toml"), "--summary", str(summary),
                        "--no-progress"], env=env, capture_output=True, text=True, timeout=600)
    if p.returncode == 77:
        pytest.skip("this kernel has no PR_SET_MDWE (Linux < 6.3)")
    assert p.returncode == 0, p.stderr
    warned = p.stderr.count("may not execute memory it writes")
    assert warned == (1 if mode == "on" else 0), p.stderr
    assert '"ticks"' in summary.read_text()


def test_the_systemd_unit_runs_the_kernels_as_python():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(root, "deploy", "canest.service")) as f:
        lines = [ln.strip() for ln in f if not ln.lstrip().startswith("#")]
    assert "MemoryDenyWriteExecute=yes" in lines and "Environment=CANEST_JIT=off" in lines


def test_the_compiled_kernels_cache_is_keyed_on_every_kernel_module(tmp_path):
    """numba keys a function's cache on its own file; a kernel compiles in constants and kernels
    of other modules (a layout's indices). A change to any kernel module must give the compiled
    kernels another cache, or machine code built against the old layout would load."""
    import shutil
    from pathlib import Path

    import canest

    src = Path(canest.__file__).parent
    probe = ("import os; from canest.kernels.jit import cache_dir; "
             "print(os.path.basename(cache_dir()))")
    names = []
    for edit in (False, True):
        root = tmp_path / ("edited" if edit else "same")
        shutil.copytree(src, root / "canest", ignore=shutil.ignore_patterns("__pycache__"))
        if edit:
            layout = root / "canest" / "kernels" / "velocity_layout.py"
            layout.write_text(layout.read_text() + "\n# another version\n")
        env = {**os.environ, "PYTHONPATH": str(root), "NUMBA_CACHE_DIR": str(tmp_path / "nb")}
        out = subprocess.run([sys.executable, "-c", probe], env=env, cwd=root,
                             capture_output=True, text=True, check=True).stdout.strip()
        names.append(out)
    assert names[0].startswith("numba-") and names[1].startswith("numba-")
    assert names[0] != names[1]
    assert (tmp_path / "nb" / names[0]).is_dir()


def test_compiling_the_kernels_into_an_empty_cache_is_announced(tmp_path):
    """numba compiling the kernels takes minutes: a process that compiles into an empty cache
    says so once (a replay would otherwise stall without a word); one that loads them from the
    cache says nothing."""
    probe = ("import logging; logging.basicConfig(level=logging.WARNING); "
             "from canest.kernels import fp; fp.sq(3.0); fp.hypot4(1.0, 2.0, 3.0, 4.0)")
    env = {**os.environ, "CANEST_JIT": "on", "NUMBA_CACHE_DIR": str(tmp_path / "nb")}
    said = []
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                           check=True)
        said.append(p.stderr.count("compiling canest's estimator kernels"))
    assert said == [1, 0], said
