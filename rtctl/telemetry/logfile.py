"""Output files of a run: checked and opened before the run starts, logs self-describing.

Every output path is checked before any work (exit 2 with one line when it cannot be
written): its directory must exist, it must not be a symbolic link (logs are opened with
O_NOFOLLOW) and, if it exists, it must be a regular file. An existing log is never
overwritten unless asked (`--overwrite`). Logs are created with mode 0640.

A CSV log starts with `#`-prefixed metadata lines (version, config path and SHA-256,
controller, rate, scenario, driver, UTC start, the code tables of `ctl_id` and
`state_id`), then the column header. `pandas.read_csv(path, comment="#")` reads it;
`read_metadata(path)` returns the metadata as a dict.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import os
import stat
import time
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any

from rtctl.core.schema import ConfigError, load_yaml

LOG_MODE = 0o640
META_PREFIX = "# "


def check_output_path(path: str | os.PathLike[str], what: str, *, overwrite: bool) -> Path:
    """Raise ConfigError (one line) unless `path` can be created or, with `overwrite`, replaced."""
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise ConfigError(f"{what} {str(path)!r}: not a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"{what} {p}: directory {parent} does not exist")
    try:
        st = p.lstat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise ConfigError(f"{what} {p}: {exc.strerror or exc}") from None
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            raise ConfigError(f"{what} {p}: is a symbolic link; refusing to follow it")
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{what} {p}: not a regular file")
        if not overwrite:
            raise ConfigError(f"{what} {p}: exists; refusing to overwrite it (give --overwrite or another path)")
        if not os.access(p, os.W_OK):
            raise ConfigError(f"{what} {p}: not writable")
    elif not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {p}: directory {parent} is not writable")
    else:
        _probe(parent, what, p)    # root passes os.access on a directory nothing can be created in
    return p


def _probe(parent: Path, what: str, p: Path) -> None:
    """Create and remove a file in `parent`: the one proof that the output can be written there."""
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".rtctl-probe-"):
            pass
    except OSError as exc:
        raise ConfigError(f"{what} {p}: directory {parent} is not writable "
                          f"({exc.strerror or type(exc).__name__})") from None


def check_output_dir(path: str | os.PathLike[str], what: str) -> Path:
    """Create directory `path` if needed and prove a file can be written in it (ConfigError if not)."""
    p = Path(path)
    try:
        if p.is_symlink():
            raise ConfigError(f"{what} {p}: is a symbolic link; refusing to follow it")
        p.mkdir(parents=True, exist_ok=True)
        if not p.is_dir():
            raise ConfigError(f"{what} {p}: not a directory")
        probe = p / f".rtctl-write-test-{os.getpid()}"
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, LOG_MODE)
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            probe.unlink()
    except ConfigError:
        raise
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot write there: {exc.strerror or exc}") from None
    return p


def open_log(path: str | os.PathLike[str], *, overwrite: bool = False, what: str = "log") -> IO[str]:
    """A new text file at `path` (mode 0640, never through a symlink); ConfigError if not possible.

    The file is locked (flock, exclusive) for as long as it is open, and an overwritten file
    is truncated only once the lock is held: a second writer given the same path (another
    daemon with `--overwrite`) is refused before it touches a byte of a live log.
    """
    p = check_output_path(path, what, overwrite=overwrite)
    flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | (0 if overwrite else os.O_EXCL)
    try:
        fd = os.open(p, flags, LOG_MODE)
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot create: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise ConfigError(f"{what} {p}: another process is writing it (the file is locked); "
                              "refusing to touch it") from None
        raise ConfigError(f"{what} {p}: cannot lock: {exc.strerror or exc}") from None
    if overwrite:
        try:
            os.ftruncate(fd, 0)
        except OSError as exc:
            os.close(fd)
            raise ConfigError(f"{what} {p}: cannot truncate: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, LOG_MODE)   # whatever the umask, and for an overwritten file too
    except OSError:
        pass
    return os.fdopen(fd, "w", encoding="utf-8", newline="")


def expand_time(path: str, start_s: float) -> str:
    """`path` with strftime fields (`%Y%m%dT%H%M%SZ`...) filled with the UTC start time."""
    return time.strftime(path, time.gmtime(start_s)) if "%" in path else path


def utc_iso(t_s: float) -> str:
    return datetime.fromtimestamp(t_s, timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def sha256_of(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 16), b""):
            h.update(block)
    return h.hexdigest()


def _extends_chain(path: Path) -> list[Path]:
    """The files a config `extends:` (nearest first), as the loader resolves them."""
    chain: list[Path] = []
    p = path
    for _ in range(32):
        try:
            parent = load_yaml(p).get("extends")
        except ConfigError:
            break
        if not isinstance(parent, str):
            break
        p = (p.parent / parent).resolve()
        if p in chain or not p.is_file():
            break
        chain.append(p)
    return chain


def log_metadata(*, command: str, config_source: str, controller: str, rate_hz: float,
                 scenario: str | None, driver: str, start_s: float,
                 extra: Mapping[str, Any] | None = None) -> dict[str, str]:
    """The metadata lines of a log, in order (all values strings)."""
    from rtctl import __version__
    from rtctl.controllers import CONTROLLER_NAMES
    from rtctl.core.lifecycle import STATE_NAMES

    src = Path(config_source)
    meta = {"rtctl_log": "1", "version": __version__, "command": command,
            "config": str(src.resolve()) if src.exists() else str(src)}
    if src.is_file():
        meta["config_sha256"] = sha256_of(src)
        for i, parent in enumerate(_extends_chain(src.resolve()), 1):
            meta[f"config_extends_{i}"] = f"{parent} sha256={sha256_of(parent)}"
    meta.update(controller=controller, rate_hz=f"{rate_hz:g}", scenario=scenario or "-", driver=driver,
                start_utc=utc_iso(start_s))
    meta["ctl_id"] = " ".join(f"{i}={n}" for i, n in enumerate(CONTROLLER_NAMES))
    meta["state_id"] = " ".join(f"{i}={n}" for i, n in enumerate(STATE_NAMES))
    meta["units"] = "in the column names (_mm, _mm_s, _ma, _n, _s); NaN: not applicable"
    meta["read_with"] = 'pandas.read_csv(path, comment="#")'
    for k, v in (extra or {}).items():
        meta[k] = str(v)
    return meta


def write_header(f: IO[str], meta: Mapping[str, str], header: str, *, name: str = "log") -> None:
    # `name` says which file in the error, e.g. "log run.csv"
    """Metadata lines, then the CSV header; flushed so a full disk shows now (ConfigError)."""
    try:
        for k, v in meta.items():
            f.write(f"{META_PREFIX}{k}: {str(v).replace(chr(10), ' ')}\n")
        f.write(header + "\n")
        f.flush()
        os.fsync(f.fileno())
    except OSError as exc:
        raise ConfigError(f"{name}: cannot write: {exc.strerror or exc}") from None


def read_metadata(path: str | os.PathLike[str]) -> dict[str, str]:
    """The `# key: value` lines at the top of a log."""
    out: dict[str, str] = {}
    with open(path, encoding="utf-8") as f:
        for line in f:
            if not line.startswith("#"):
                break
            key, _, value = line[1:].strip().partition(":")
            out[key.strip()] = value.strip()
    return out


def remove_quietly(paths: Sequence[str | os.PathLike[str]]) -> None:
    for p in paths:
        try:
            os.unlink(p)
        except OSError:
            pass
