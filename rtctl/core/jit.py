"""The compiler of the numerical kernels: numba's `njit`, cached on disk, or none.

Each kernel (the plant's step, the observers, the disturbance observer, the control laws) is
written once, as a plain Python function over floats and float64 arrays, and decorated with
`kernel`. With numba importable it is compiled to machine code on first call and the machine
code is cached beside the module's bytecode (`__pycache__`, or numba's user cache where that is
not writable), so a later process loads it instead of compiling. Without numba, or with
`RTCTL_JIT=0` in the environment, the same function runs as Python: same results, slower.
There is no second copy of any law.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["kernel", "JIT_ENABLED", "jit_status"]

F = TypeVar("F", bound=Callable[..., Any])

_WANTED = os.environ.get("RTCTL_JIT", "1").strip().lower() not in ("0", "false", "no", "off")
_REASON = "RTCTL_JIT=0 in the environment"

_njit: Callable[..., Any] | None = None
if _WANTED:
    try:
        from numba import njit as _numba_njit
    except ImportError as exc:  # no wheel for this platform: the kernels run as Python
        _REASON = f"numba is not importable ({exc})"
    else:
        _njit = _numba_njit

JIT_ENABLED = _njit is not None


def kernel(fn: F) -> F:
    """Compile `fn` with numba (nopython, cached, no fastmath: bit-for-bit IEEE arithmetic).

    Where no cache directory is writable (a read-only install run by a user without a home,
    NUMBA_CACHE_DIR unusable) numba refuses `cache=True` at decoration; the kernel is then
    compiled in each process instead of failing the import."""
    if _njit is None:
        return fn
    options = {"nogil": True, "fastmath": False, "error_model": "numpy"}
    try:
        return _njit(cache=True, **options)(fn)  # type: ignore[no-any-return]
    except RuntimeError as exc:
        if "no locator available" not in str(exc):
            raise
        return _njit(cache=False, **options)(fn)  # type: ignore[no-any-return]


def jit_status() -> str:
    """One line for `--version`-style reports: compiled, or why not."""
    if JIT_ENABLED:
        import numba
        return f"compiled kernels (numba {numba.__version__})"
    return f"Python kernels: {_REASON}"
