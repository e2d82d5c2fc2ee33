"""When a kernel runs compiled: numba where it is installed and allowed, the same Python function
otherwise.

``CANEST_JIT`` chooses, per process:

- ``auto`` (the default): kernels run as Python until the process asks for them compiled
  (:func:`use_compiled`): ``canest replay`` from its :data:`AUTO_TICKS`-th tick (30 s of
  driving at 100 Hz: as Python a replay tick costs ≈ 0.2 ms more than compiled, loading numba
  and the cached kernels ≈ 0.7 s, so by then the Python ticks have cost what the load would;
  each replay starts as Python, :func:`use_python`, so a recording switches at the same tick
  however it is chunked and whatever ran before it), ``canest run`` at its start. A short
  replay pays neither numba's import nor its load; a long one and the daemon run compiled.
- ``on``: compiled from the first call.
- ``off``: always Python. The shipped systemd unit (``deploy/canest.service``) sets it with
  ``MemoryDenyWriteExecute=yes``: a JIT writes machine code into memory it then executes, which
  that forbids. (Where numba finds no executable memory the kernels run as Python anyway, with
  one warning.)

A kernel may call other kernels (module globals): compiled, it calls their compiled functions.
The compiled and the Python function compute the same arithmetic; their results agree to
rounding (the matrix products' summation order, ≲ 1e-12 relative), which the tests check. A
kernel numba cannot compile runs as Python, with one warning.
"""
from __future__ import annotations

import functools
import logging
import os
import types
from pathlib import Path
from typing import Callable

log = logging.getLogger(__name__)

AUTO_TICKS = 3000
MODES = ("auto", "on", "off")
_KERNELS: list = []      # every kernel made, for use_compiled


def mode() -> str:
    m = os.environ.get("CANEST_JIT", "auto").strip().lower() or "auto"
    if m not in MODES:
        raise ValueError(f"CANEST_JIT={m!r}: expected one of {', '.join(MODES)}")
    return m


class Kernel:
    """A kernel function, called as Python or compiled (see the module docstring). ``py`` is the
    Python function itself (or the faster one given for it); :meth:`compiled` the numba-compiled
    one, or None where numba is not installed or cannot compile it."""

    __slots__ = ("py", "_fn", "_jitted", "_bound", "__name__", "__wrapped__")

    def __init__(self, fn: Callable, python: Callable | None = None):
        self.py = python or fn
        self.__name__ = fn.__name__
        self.__wrapped__ = fn
        self._jitted = None          # None: not tried; False: cannot compile
        self._bound = None
        self._fn = self._switch if mode() == "on" else self._as_python
        _KERNELS.append(self)

    def __call__(self, *args):
        return self._fn(*args)

    def _as_python(self, *args):
        self._fn = self.python()
        return self._fn(*args)

    def python(self) -> Callable:
        """The Python function with the kernels it calls bound as their Python functions in
        turn (what a call of the kernel runs as Python: no dispatch per inner call)."""
        if self._bound is None:
            fn = self.py
            if fn is self.__wrapped__:
                fn = _bind_inner(fn, {name: k.python() for name, k in _inner_kernels(fn)})
            self._bound = fn
        return self._bound

    def _switch(self, *args):
        fn = self.compiled()
        if fn is None:
            self._fn = self.python()
            return self._fn(*args)
        try:
            out = fn(*args)      # numba compiles for these argument types on this first call
        except Exception as e:
            if not _is_numba_error(e):
                raise
            log.warning("kernel %s runs as Python: numba cannot compile it (%s)", self.__name__,
                        str(e).splitlines()[0] if str(e) else type(e).__name__)
            self._jitted = False
            self._fn = self.python()
            return self._fn(*args)
        self._fn = fn
        return out

    @property
    def runs_python(self) -> bool:
        """Whether the next call runs the Python function (not compiled, nor to be compiled
        first): where a caller passes lists of Python floats rather than numpy arrays, whose
        scalars make the Python function several times slower."""
        fn = self._fn
        return fn is self._bound or (fn is not self._jitted and fn == self._as_python)

    @property
    def is_compiled(self) -> bool:
        """Whether calls now run the compiled function."""
        return bool(self._jitted) and self._fn is self._jitted

    def compiled(self):
        if self._jitted is None:
            self._jitted = _compile(self.__wrapped__) or False
        return self._jitted or None


def _inner_kernels(fn: Callable):
    """(name, kernel) of each kernel ``fn`` calls by a global name."""
    g = fn.__globals__
    return [(name, g[name]) for name in dict.fromkeys(fn.__code__.co_names)
            if isinstance(g.get(name), Kernel)]


def _bind_inner(fn: Callable, inner: dict) -> Callable:
    """``fn`` with those global names bound to ``inner``'s functions (``fn`` itself if none)."""
    if not inner:
        return fn
    return types.FunctionType(fn.__code__, dict(fn.__globals__, **inner), fn.__name__,
                              fn.__defaults__, fn.__closure__)


def _is_numba_error(e: Exception) -> bool:
    try:
        from numba.core.errors import NumbaError
    except ImportError:  # pragma: no cover
        return False
    return isinstance(e, NumbaError)


_njit = None     # numba's njit once imported; False where it cannot be
_on_numba: list[Callable] = []


def when_compiling(fn: Callable) -> Callable:
    """Decorator: ``fn()`` runs once numba is imported to compile a kernel (at once if it is
    already): where a module registers numba implementations of functions its kernels call, so
    that a process that never compiles never imports numba."""
    if _njit:
        fn()
    else:
        _on_numba.append(fn)
    return fn


def _numba_njit():
    global _njit
    if _njit is None:
        try:
            from numba import njit
            _njit = njit
            for fn in _on_numba:
                fn()
        except ImportError:
            _njit = False
        except OSError as e:    # llvmlite's check: no executable memory (MemoryDenyWriteExecute)
            log.warning("canest's kernels run as Python: this process may not execute memory "
                        "it writes (%s); set CANEST_JIT=off to say so", e)
            _njit = False
    return _njit


@functools.lru_cache(maxsize=None)
def cache_dir() -> str:
    """Where numba caches the compiled kernels: ``numba-<hash of every kernel module's source>``
    under ``NUMBA_CACHE_DIR``, else beside the kernels (``__pycache__``), else in the user's cache
    directory. numba keys a function's cache on its own source file alone, while a kernel
    compiles in the layout constants and the kernels it imports from the others: machine code
    built against another version of any of them must not load. Beside the kernels, other
    versions' caches are removed. Called only to compile (its imports are not start-up's)."""
    import hashlib
    import shutil
    import tempfile

    h = hashlib.sha256()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    name = "numba-" + h.hexdigest()[:16]
    user = os.environ.get("NUMBA_CACHE_DIR")
    candidates = [user] if user else [
        str(Path(__file__).parent / "__pycache__"),
        os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "canest")]
    for base in candidates:
        path = os.path.join(base, name)
        try:
            os.makedirs(path, exist_ok=True)
            tempfile.TemporaryFile(dir=path).close()
        except OSError:
            continue
        if base == candidates[0] and not user:      # this install's own: the old ones go
            for old in Path(base).iterdir():
                if old.name.startswith("numba-") and old.name != name and old.is_dir():
                    shutil.rmtree(old, ignore_errors=True)
                elif old.suffix in (".nbi", ".nbc"):
                    old.unlink(missing_ok=True)
        return path
    return ""


def _compile(fn: Callable):
    """``fn`` compiled; the kernels it calls (globals of its module) are bound compiled too. Its
    cache is in :func:`cache_dir` (numba's ``CACHE_DIR`` is set only while it is made)."""
    njit = _numba_njit()
    if not njit:
        return None
    inner = {name: k.compiled() for name, k in _inner_kernels(fn)}
    if any(c is None for c in inner.values()):
        return None
    fn = _bind_inner(fn, inner)
    from numba.core import config

    where = cache_dir()
    if not where:           # no writable cache directory: compiled in each process
        _announce("no writable cache directory: they are compiled in each process")
        return njit(nogil=True)(fn)
    if not _announced and _empty_at_first_look(where):
        _announce(f"once for this install, cached in {where}")
    before = config.CACHE_DIR
    config.CACHE_DIR = where
    try:
        return njit(cache=True, nogil=True)(fn)
    except RuntimeError:
        return njit(nogil=True)(fn)
    finally:
        config.CACHE_DIR = before


_announced = False


@functools.lru_cache(maxsize=None)
def _empty_at_first_look(where: str) -> bool:
    """Whether the kernels' cache held no compiled kernel when this process first compiled one
    (looked at once: the kernels compiled after it fill it)."""
    return not any(Path(where).rglob("*.nbi"))


def _announce(why: str) -> None:
    """One warning a process: numba compiling the kernels takes minutes, which a replay or the
    daemon would otherwise spend without a word."""
    global _announced
    if not _announced:
        _announced = True
        log.warning("compiling canest's estimator kernels (a few minutes; %s)", why)


def kernel(fn: Callable | None = None, *, python: Callable | None = None):
    """Decorator: ``fn`` as a :class:`Kernel`. With ``python``, that function is the Python path
    (one that computes the same bits faster, e.g. a builtin) and ``fn`` the one compiled."""
    if fn is None:
        return lambda f: Kernel(f, python)
    return Kernel(fn, python)


def use_compiled() -> bool:
    """From now on every kernel of this process runs compiled (compiled at its next call, or
    loaded from numba's cache), unless ``CANEST_JIT=off``; False when it is off."""
    if mode() == "off":
        return False
    for k in _KERNELS:
        if not k.is_compiled and k._jitted is not False:
            k._fn = k._switch
    return True


def use_python() -> None:
    """From now on every kernel runs as Python (``auto`` only; ``on`` stays compiled). What was
    compiled stays cached for the next :func:`use_compiled`."""
    if mode() != "auto":
        return
    for k in _KERNELS:      # a kernel not run as Python yet binds its inner kernels at its first call
        k._fn = k._bound if k._bound is not None else k._as_python
