"""rtctl/core/jit.py: a kernel still imports and runs where no cache directory is writable; a cached
kernel that calls another module's kernel follows that module's changes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rtctl.core.jit import JIT_ENABLED

MODULE = """\
from rtctl.core.jit import kernel

@kernel
def twice(x):
    return 2.0 * x
"""


def test_kernel_without_a_writable_cache_dir_compiles_per_process(tmp_path: Path) -> None:
    """A read-only install run by a user without a home: the module's `__pycache__`, the user
    cache and NUMBA_CACHE_DIR all unusable (here: paths through a regular file)."""
    if not JIT_ENABLED:
        pytest.skip("the kernels run as Python here: no cache to look for")
    (tmp_path / "ro_kernel.py").write_text(MODULE)
    (tmp_path / "__pycache__").write_text("")        # not a directory: nothing can be written there
    blocked = tmp_path / "__pycache__" / "cache"
    env = dict(os.environ, HOME=str(blocked), XDG_CACHE_HOME=str(blocked), NUMBA_CACHE_DIR=str(blocked),
               PYTHONPATH=str(tmp_path), PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([sys.executable, "-c", "import ro_kernel; print(ro_kernel.twice(1.5))"],
                          env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["3.0"]


def test_kernels_run_as_python_where_the_system_refuses_executable_memory(tmp_path: Path) -> None:
    """systemd's MemoryDenyWriteExecute=yes (here the kernel's own switch of the same policy,
    prctl PR_SET_MDWE, Linux 6.3 and later): numba cannot map machine code, so the kernels run
    as Python, with the reason in `jit_status`, instead of failing the first compile."""
    code = ("import ctypes, os, sys\n"
            "libc = ctypes.CDLL(None, use_errno=True)\n"
            "if libc.prctl(65, 1, 0, 0, 0) != 0:\n"        # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
            "    print('unsupported', os.strerror(ctypes.get_errno())); sys.exit(0)\n"
            "from rtctl.core import jit\n"
            "from rtctl.config import default_config_path, load_config\n"
            "from rtctl.hil.plant.hydraulics import Plant\n"
            "c = load_config(default_config_path())\n"
            "p = Plant(c.plant, 0.03)\nfor _ in range(50): p.step(0.005, 0.0, 1e-3)\n"
            "print(jit.JIT_ENABLED, jit.jit_status(), p.x_m > 0.03)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path, env={k: v for k, v in os.environ.items() if k != "RTCTL_JIT"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    if proc.stdout.startswith("unsupported"):
        pytest.skip(f"this kernel has no PR_SET_MDWE: {proc.stdout.strip()}")
    assert proc.stdout.split()[0] == "False" and "refuses executable memory" in proc.stdout
    assert proc.stdout.split()[-1] == "True"


CALLEE = """\
from rtctl.core.jit import kernel

@kernel
def law(x):
    return {gain} * x
"""

CALLER = """\
from rtctl.core.jit import kernel
from callee_kernel import law

@kernel
def run(x):
    return law(x) + 1.0
"""


def test_cached_kernel_follows_the_kernels_it_calls_from_another_module(tmp_path: Path) -> None:
    """numba checks a cached kernel against its own file only; the caller here is recompiled
    when the callee's module changes, and loaded from the cache when nothing changed."""
    if not JIT_ENABLED:
        pytest.skip("the kernels run as Python here: no cache to look for")
    (tmp_path / "caller_kernel.py").write_text(CALLER)
    env = dict(os.environ, PYTHONPATH=str(tmp_path), PYTHONDONTWRITEBYTECODE="1")
    env.pop("NUMBA_CACHE_DIR", None)
    code = ("import caller_kernel as c; r = c.run(1.5); "
            "print(r, sum(c.run.stats.cache_hits.values()))")

    def run() -> list[str]:
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                              timeout=120, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc.stdout.split()

    (tmp_path / "callee_kernel.py").write_text(CALLEE.format(gain="2.0"))
    assert run() == ["4.0", "0"]          # compiled
    assert run() == ["4.0", "1"]          # loaded from the cache
    (tmp_path / "callee_kernel.py").write_text(CALLEE.format(gain="3.0"))
    assert run() == ["5.5", "0"]          # the callee changed: compiled again, not the old code
