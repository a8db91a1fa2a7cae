"""The compiler of the numerical kernels: numba's `njit`, cached on disk, or none.

Each kernel (the plant's step, the observers, the disturbance observer, the control laws) is
written once, as a plain Python function over floats and float64 arrays, and decorated with
`kernel`. With numba importable it is compiled to machine code on first call and the machine
code is cached beside the module's bytecode (`__pycache__`, or numba's user cache where that is
not writable), so a later process loads it instead of compiling; the cache goes stale when
the kernel's module, or one it imports kernels from, changes. Without numba, or with
`RTCTL_JIT=0` in the environment, or where the system refuses executable memory (systemd's
`MemoryDenyWriteExecute=yes`), the same function runs as Python: same results, slower.
There is no second copy of any law.

The classes around the kernels hold their state and coefficients in float64 arrays that the
kernels update in place; `ArrayField` reads one element back as a plain attribute.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["kernel", "ArrayField", "JIT_ENABLED", "jit_status"]

F = TypeVar("F", bound=Callable[..., Any])

_WANTED = os.environ.get("RTCTL_JIT", "1").strip().lower() not in ("0", "false", "no", "off")
_REASON = "RTCTL_JIT=0 in the environment"

_njit: Callable[..., Any] | None = None
if _WANTED:
    try:
        from numba import njit as _numba_njit   # numba checks at import that it may map machine code
    except ImportError as exc:  # no wheel for this platform: the kernels run as Python
        _REASON = f"numba is not importable ({exc})"
    except OSError as exc:      # e.g. systemd's MemoryDenyWriteExecute=yes, SELinux's execmem
        _REASON = f"the system refuses executable memory ({exc.strerror or exc})"
    else:
        _njit = _numba_njit

JIT_ENABLED = _njit is not None


def _register_cbrt() -> None:
    """`math.cbrt` in the kernels as a call of libm's `cbrt`, the function CPython's math.cbrt
    calls, so a kernel has the same source and bits compiled or not. (numba has no math.cbrt;
    its np.cbrt is pow(x, 1/3) that LLVM may turn into cbrt, and run as Python would be
    numpy's own.)"""
    from numba.core.typing.mathdecl import registry
    if any(fn is math.cbrt for fn, _ in registry.globals):
        return                                   # a numba that has it
    from llvmlite import ir
    from numba.core import cgutils, types
    from numba.extending import intrinsic, overload

    @intrinsic
    def libm_cbrt(typingctx: Any, x: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType()])
            fn = cgutils.insert_pure_function(builder.module, fnty, name="cbrt")
            return builder.call(fn, args)
        return types.float64(types.float64), codegen

    @overload(math.cbrt)
    def cbrt_float(x):  # type: ignore[no-untyped-def]  # numba matches its parameters to the impl's
        if isinstance(x, (types.Float, types.Integer)):
            return lambda x: libm_cbrt(float(x))
        return None


if JIT_ENABLED:
    _register_cbrt()


def kernel(fn: F) -> F:
    """Compile `fn` with numba (nopython, cached, no fastmath: bit-for-bit IEEE arithmetic).

    Where no cache directory is writable (a read-only install run by a user without a home,
    NUMBA_CACHE_DIR unusable) numba refuses `cache=True` at decoration; the kernel is then
    compiled in each process instead of failing the import. The cached code also follows the
    source of the kernels `fn` calls from other modules (`_follow_callees`)."""
    if _njit is None:
        return fn
    options = dict(nogil=True, fastmath=False, error_model="numpy")
    try:
        compiled = _njit(cache=True, **options)(fn)
    except RuntimeError as exc:
        if "no locator available" not in str(exc):
            raise
        return _njit(cache=False, **options)(fn)  # type: ignore[no-any-return]
    if not _stamp_with_sources(compiled, _kernel_sources(fn)):
        compiled = _njit(cache=False, **options)(fn)
    return compiled  # type: ignore[no-any-return]


def _kernel_sources(fn: Callable[..., Any]) -> tuple[str, ...]:
    """The files whose code a compiled `fn` may embed: its own module's, this module's (math.cbrt)
    and, transitively, those of the modules it imports kernels from (their code and their
    constants, e.g. state-array indices, are frozen into `fn`'s machine code)."""
    files: set[str] = {__file__}
    todo = [fn.__globals__]
    seen: set[int] = set()
    while todo:
        g = todo.pop()
        if id(g) in seen:
            continue
        seen.add(id(g))
        if isinstance(g.get("__file__"), str):
            files.add(g["__file__"])
        for v in list(g.values()):
            py = getattr(v, "py_func", None)
            if py is not None and hasattr(v, "_cache") and hasattr(py, "__globals__"):
                todo.append(py.__globals__)
    return tuple(sorted(files))


def _stamp_with_sources(compiled: Any, files: tuple[str, ...]) -> bool:
    """Make the disk cache of `compiled` stale when any of `files` changes.

    numba checks a cached kernel against its own source file only: a kernel that calls kernels
    of other modules would load their old machine code after those modules change. Its cache
    index's stamp is widened to the content of every file in `files`. False where this numba's
    cache has no such stamp (then the kernel is compiled uncached)."""
    cache_file = getattr(getattr(compiled, "_cache", None), "_cache_file", None)
    if cache_file is None or not hasattr(cache_file, "_source_stamp"):
        return False
    digests = tuple(_digest(path, os.stat(path).st_mtime_ns) for path in files)
    cache_file._source_stamp = (cache_file._source_stamp, digests)
    return True


@functools.lru_cache(maxsize=None)
def _digest(path: str, mtime_ns: int) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def jit_status() -> str:
    """One line for `--version`-style reports: compiled, or why not."""
    if JIT_ENABLED:
        import numba
        return f"compiled kernels (numba {numba.__version__})"
    return f"Python kernels: {_REASON}"


class ArrayField:
    """A read-only attribute backed by element `index` of the instance's array attribute `array`:
    a class's view of the state or coefficients its kernels update in place. `kind` converts
    the float read (int for counts, bool for flags)."""

    __slots__ = ("array", "index", "kind", "doc", "name")

    def __init__(self, array: str, index: int, doc: str = "",
                 kind: Callable[[float], Any] = float) -> None:
        self.array = array
        self.index = index
        self.kind = kind
        self.doc = doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: object, owner: type | None = None) -> Any:
        if obj is None:
            return self
        v = getattr(obj, self.array).item(self.index)
        return v if self.kind is float else self.kind(v)

    def __set__(self, obj: object, value: object) -> None:
        raise AttributeError(f"{self.name} is read-only: the kernels own it")
