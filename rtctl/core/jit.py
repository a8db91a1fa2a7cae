"""The compiler of the numerical kernels: numba's `njit`, cached on disk, or none.

Each kernel (the plant's step, the observers, the disturbance observer, the control laws) is
written once, as a plain Python function over floats and float64 arrays, and decorated with
`kernel`. With numba importable it is compiled to machine code on first call and the machine
code is cached beside the module's bytecode (`__pycache__`, or numba's user cache where that is
not writable), so a later process loads it instead of compiling. Without numba, or with
`RTCTL_JIT=0` in the environment, the same function runs as Python: same results, slower.
There is no second copy of any law: a kernel may call another module's kernel (the fit runs
the plant's), and its cached machine code then follows that module's source too.
"""

from __future__ import annotations

import hashlib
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
    compiled in each process instead of failing the import. The cached code also follows the
    source of the kernels `fn` calls from other modules (`_follow_callees`)."""
    if _njit is None:
        return fn
    options = {"nogil": True, "fastmath": False, "error_model": "numpy"}
    try:
        compiled = _njit(cache=True, **options)(fn)
    except RuntimeError as exc:
        if "no locator available" not in str(exc):
            raise
        return _njit(cache=False, **options)(fn)  # type: ignore[no-any-return]
    if not _follow_callees(compiled):
        return _njit(cache=False, **options)(fn)  # type: ignore[no-any-return]
    return compiled  # type: ignore[no-any-return]


def _callee_files(fn: Callable[..., Any], seen: set[Any]) -> set[str]:
    """Source files of the kernels `fn` calls by a global name, and of those they call."""
    files: set[str] = set()
    codes = [fn.__code__]
    while codes:
        code = codes.pop()
        codes += [c for c in code.co_consts if hasattr(c, "co_names")]
        for name in code.co_names:
            py = getattr(fn.__globals__.get(name), "py_func", None)   # a compiled kernel's Python
            if py is not None and py not in seen:
                seen.add(py)
                files.add(py.__code__.co_filename)
                files |= _callee_files(py, seen)
    return files


def _follow_callees(compiled: Any) -> bool:
    """Key `compiled`'s disk cache on the source of the kernels it calls from other files too.

    numba checks a cached kernel against its own file only: one calling another module's kernel
    would run that kernel's old code after the module changed. The hash of each such file joins
    the cache's index key (numba's `_index_key`), found when the kernel first compiles or loads,
    once its module has imported its callees. False where that hook is missing (another numba):
    the kernel then compiles per process, always current."""
    try:
        from numba.core.caching import FunctionCache
    except ImportError:
        return False
    if not callable(getattr(FunctionCache, "_index_key", None)) or not hasattr(compiled, "_cache"):
        return False
    py_func = compiled.py_func

    class _Cache(FunctionCache):  # type: ignore[misc, valid-type]
        def _index_key(self, sig: Any, codegen: Any) -> Any:
            key = super()._index_key(sig, codegen)
            files = sorted(_callee_files(py_func, {py_func}) - {py_func.__code__.co_filename})
            if not files:
                return key
            digests = []
            for path in files:
                with open(path, "rb") as f:
                    digests.append(hashlib.sha256(f.read()).hexdigest())
            return (*key, tuple(digests))

    compiled._cache = _Cache(py_func)
    return True


def jit_status() -> str:
    """One line for `--version`-style reports: compiled, or why not."""
    if JIT_ENABLED:
        import numba
        return f"compiled kernels (numba {numba.__version__})"
    return f"Python kernels: {_REASON}"
