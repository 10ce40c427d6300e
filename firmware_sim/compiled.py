"""Optional compilation (numba) of the plain-float kernels of the simulated vehicle.

Owns `compiled(entry, helpers, sample_args)`: the function `entry` and the functions it
calls (`helpers`, plain Python functions of floats and tuples) compiled together by numba
(nopython, no fast-math, so every + - * / and sqrt is the same IEEE operation as in Python),
or None where numba is not installed, the compilation fails, or EDGEFLIGHT_JIT=0 is set.
The Python functions stay the reference and the fallback: callers use `compiled(...) or
entry`. The source is the caller's; nothing here knows what a kernel computes.

Compiled code is cached on disk (numba's cache=True: next to the module, or numba's user
cache folder when the package folder is read-only); when no cache folder is writable the
kernel is compiled in memory each run. The first call (compilation or cache load) is made
here, so its cost shows up once, in `compile_seconds`, not in the first flight step.
Must not: import numba at module import (it is an optional dependency); hold any physics.
"""

from __future__ import annotations

import os
import time
import types
import warnings

__all__ = ["compiled", "available", "unavailable_reason", "compile_seconds", "compiled_integrate"]

_KERNELS: dict = {}
compile_seconds: dict[str, float] = {}
"""Seconds each compiled kernel took to compile (or load from the cache) in this process."""
_REASON: list[str] = []


def _numba():
    if os.environ.get("EDGEFLIGHT_JIT", "1").strip() in ("0", "off", "no", "false"):
        _REASON[:] = ["EDGEFLIGHT_JIT=0"]
        return None
    try:
        import numba
    except ImportError:
        _REASON[:] = ["numba is not installed (pip install edgeflight[firmware_sim])"]
        return None
    return numba


def available() -> bool:
    """True when numba can be used (installed, not switched off)."""
    return _numba() is not None


def unavailable_reason() -> str:
    """Why the last `compiled` call returned None ('' if it did not)."""
    return _REASON[0] if _REASON else ""


def _jit(numba, func, cache: bool):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba's cache warnings: the fallback below handles them
        return numba.njit(cache=cache, fastmath=False, nogil=True)(func)


def compiled(entry, helpers=(), sample_args=None):
    """`entry` compiled with the `helpers` it calls (all module-level functions of one
    module), warmed up with `sample_args`; None when that is not possible."""
    key = (entry.__module__, entry.__qualname__)
    if key in _KERNELS:
        return _KERNELS[key]
    numba = _numba()
    kernel = None
    if numba is not None:
        for cache in (True, False):
            try:
                scope = dict(entry.__globals__)  # the module's globals, helpers swapped for compiled ones
                for f in (*helpers, entry):
                    clone = types.FunctionType(f.__code__, scope, f.__name__, f.__defaults__, f.__closure__)
                    clone.__qualname__, clone.__module__ = f.__qualname__, f.__module__
                    scope[f.__name__] = _jit(numba, clone, cache)
                kernel = scope[entry.__name__]
                t0 = time.perf_counter()
                if sample_args is not None:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        kernel(*sample_args)
                compile_seconds[entry.__qualname__] = time.perf_counter() - t0
                _REASON[:] = []
                break
            except Exception as exc:  # noqa: BLE001 -- any failure: the next option, finally Python
                _REASON[:] = [f"numba could not compile {entry.__qualname__}: {type(exc).__name__}: {exc}"[:300]]
                kernel = None
    _KERNELS[key] = kernel
    return kernel


def compiled_integrate():
    """`uav.quad_scalar.integrate` compiled (None without numba): the simulated vehicle's
    rigid-body step, for `ScalarQuadrotor(kernel=...)`."""
    from uav.quad_scalar import INTEGRATE_HELPERS, integrate

    z3, eye = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    return compiled(integrate, INTEGRATE_HELPERS, (True, z3, z3, eye, z3, 9.0, z3, (0.0, 0.0, 9.81), 0.004, z3))
