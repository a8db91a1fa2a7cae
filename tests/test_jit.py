"""rtctl/core/jit.py: a kernel still imports and runs where no cache directory is writable."""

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
