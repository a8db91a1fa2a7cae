"""The control socket's Unix-socket ends: taking the path (the daemon's instance lock) and the
client's one request (`rtctl ctl`). The server is rtctl/daemon/control_socket.py."""

from __future__ import annotations

import errno
import json
import os
import socket
import stat
import time
from collections.abc import Mapping
from typing import Any

from rtctl.core.text import json_ready

# Connections the kernel queues before accept(): a burst of clients beyond the default 8
# got EAGAIN; the client also retries (`request`).
LISTEN_BACKLOG = 128
_MAX_PATH_BYTES = 107  # sun_path is 108 bytes including the terminating NUL


class ControlSocketError(Exception):
    """The socket could not be created or reached; the message is one line."""


def encode(obj: Mapping[str, Any]) -> bytes:
    return (json.dumps(json_ready(obj), allow_nan=False, separators=(",", ":")) + "\n").encode()


def socket_is_live(path: str) -> bool:
    """Whether a process accepts connections on the Unix socket at `path`.

    Only a refused connection (or no file) means nobody listens. Any other failure - EACCES
    on a socket another user's daemon owns, EPERM - says nothing about it: ControlSocketError,
    so that a live socket is never taken for a stale one and unlinked."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.setblocking(False)
    try:
        probe.connect(path)
    except (BlockingIOError, InterruptedError):
        return True           # EAGAIN: its accept queue is full, so someone listens
    except (ConnectionRefusedError, FileNotFoundError):
        return False
    except OSError as exc:
        raise ControlSocketError(f"control socket {path}: cannot tell whether a daemon listens on it "
                                 f"({exc.strerror or exc}); refusing to replace it") from None
    finally:
        probe.close()
    return True


def bind_unix(path: str) -> socket.socket:
    """A listening socket at `path`, mode 0600; a stale socket file is replaced, a live one is an error."""
    if len(os.fsencode(path)) > _MAX_PATH_BYTES:
        raise ControlSocketError(f"control socket path too long ({len(os.fsencode(path))} > "
                                 f"{_MAX_PATH_BYTES} bytes): {path}")
    parent = os.path.dirname(path)
    try:
        if parent:
            os.makedirs(parent, mode=0o700, exist_ok=True)
        try:
            mode = os.lstat(path).st_mode
        except FileNotFoundError:
            mode = None
        if mode is not None:
            if not stat.S_ISSOCK(mode):
                raise ControlSocketError(f"control socket path exists and is not a socket: {path}")
            if socket_is_live(path):
                raise ControlSocketError(f"another rtctl is listening on {path}")
            os.unlink(path)  # stale: the connection was refused, nobody listens
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o177)
        try:
            sock.bind(path)
        finally:
            os.umask(old)
        os.chmod(path, 0o600)
        sock.listen(LISTEN_BACKLOG)
    except OSError as exc:
        raise ControlSocketError(f"cannot create the control socket {path}: {exc.strerror or exc}") from None
    return sock


def _connect(path: str, timeout_s: float) -> socket.socket:
    """A connected socket; EAGAIN (the daemon's accept queue full) retried until the timeout."""
    give_up = time.monotonic() + timeout_s
    nap = 0.001
    while True:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(timeout_s)
        try:
            sock.connect(path)
            return sock
        except BlockingIOError:
            # the queue drains within a few ms: wait and try again on a fresh socket
            sock.close()
            if time.monotonic() + nap > give_up:
                raise ControlSocketError(f"cannot connect to {path}: the daemon's queue stayed full "
                                         f"for {timeout_s:g} s") from None
            time.sleep(nap)
            nap = min(2 * nap, 0.05)
        except OSError as exc:
            sock.close()
            hint = "" if exc.errno == errno.EACCES else " (is `rtctl run` running?)"
            raise ControlSocketError(f"cannot connect to {path}: {exc.strerror or exc}{hint}") from None


def request(path: str, obj: Mapping[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one request to the daemon at `path` and return its reply (ControlSocketError if unreachable)."""
    sock = _connect(path, timeout_s)
    try:
        try:
            sock.sendall(encode(obj))
            buf = bytearray()
            while b"\n" not in buf:
                chunk = sock.recv(65536)
                if not chunk:
                    break
                buf += chunk
        except OSError as exc:
            raise ControlSocketError(f"{path}: {exc.strerror or exc}") from None
    finally:
        sock.close()
    line, _, _ = bytes(buf).partition(b"\n")
    try:
        reply = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ControlSocketError(f"{path}: the daemon's reply is not JSON: {line[:80]!r}") from None
    if not isinstance(reply, dict):
        raise ControlSocketError(f"{path}: the daemon's reply is not a JSON object")
    return reply
