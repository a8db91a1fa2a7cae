"""The daemon's control socket: a Unix stream socket (mode 0600) speaking JSON lines.

Each request is one line holding a JSON object with a "cmd" key; each reply is one
line holding a JSON object with "ok" (and "error" when not ok). Requests are parsed
and validated here and in the handler, in this thread: a malformed request gets an
error reply and never reaches the loop.

The server shares the interpreter with the control loop, so what it may spend is
bounded (see the constants below): a request rate (beyond it, every request but
`status` and `stop` is answered with a one-line "busy" error) and a duty cycle (the
CPU time the control thread may take per second of wall time; past it the server
stops reading and the requests wait in the kernel, so a flood slows its client, not
the loop).
"""

from __future__ import annotations

import json
import logging
import os
import selectors
import socket
import stat
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from rtctl.daemon.rate_limit import TokenBucket
from rtctl.core.text import json_ready

log = logging.getLogger("rtctl.control")

MAX_LINE_BYTES = 64 * 1024
# Connections the kernel queues before accept(): a burst of clients beyond the default 8
# got EAGAIN; the client also retries (`request`).
LISTEN_BACKLOG = 128
# Open connections served at once; a new one beyond this closes the least recently active
# (idle or half-open clients cannot lock `status` and `stop` out).
MAX_CLIENTS = 32
# An integer literal longer than this is not a number any request needs (JSON allows any).
_MAX_INT_DIGITS = 30
_MAX_PATH_BYTES = 107  # sun_path is 108 bytes including the terminating NUL

REQUEST_RATE_HZ = 50.0
"""Requests a second served beyond `status` and `stop` (sustained). An operator or a
supervising program sends a few a second; a `switch` builds a controller and a scenario
`reference` reads a file in this thread, so a client sending more is refused ("busy")
rather than served at the loop's expense."""
REQUEST_BURST = 50
"""Requests served at once above the sustained rate (a script's burst, 50 clients at once)."""
ALWAYS_SERVED = frozenset({"status", "stop"})
"""Never refused as busy: the operator must always be able to look and to stop (they are
bounded by the duty cycle only, like everything the server does)."""
DUTY_CYCLE = 0.05
"""CPU time the control thread may take per second of wall time. Every interpreter-lock
hand-over between it and the loop can delay a cycle by up to the switch interval (the
daemon's `gil_switch_interval_us`), so the server's share is kept to 5 % of a core: at
1 kHz, 50 us a period on average, a quarter of the loop's 200 us spin margin. A flood at
full speed measured ~230-500 requests/s and 1-20 % missed deadlines without this bound."""
DUTY_BURST_S = 0.010
"""CPU time the server may spend at once above its duty cycle (a burst of requests after an
idle spell: ~50 `status` replies)."""
MAX_THROTTLE_S = 0.5
"""Longest pause the duty cycle imposes at once (one very costly request must not stall the
server for longer)."""

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class RequestError(Exception):
    """A request that cannot be served; the message is the reply's one-line "error"."""


class ControlSocketError(Exception):
    """The socket could not be created or reached; the message is one line."""


def encode(obj: Mapping[str, Any]) -> bytes:
    return (json.dumps(json_ready(obj), allow_nan=False, separators=(",", ":")) + "\n").encode()


def _parse_int(text: str) -> int:
    if len(text.lstrip("-")) > _MAX_INT_DIGITS:
        raise RequestError(f"malformed request: an integer of {len(text)} digits")
    return int(text)


def parse_request(line: bytes) -> dict[str, Any]:
    """One request line -> its object; RequestError when it is not a JSON object with a string "cmd"."""
    try:
        obj = json.loads(line.decode("utf-8"), parse_int=_parse_int)
    except UnicodeDecodeError:
        raise RequestError("malformed request: not UTF-8") from None
    except json.JSONDecodeError as exc:
        raise RequestError(f"malformed request: invalid JSON ({exc.msg} at column {exc.colno})") from None
    except RecursionError:
        raise RequestError("malformed request: nested too deeply") from None
    if not isinstance(obj, dict):
        raise RequestError(f"malformed request: expected a JSON object, got {type(obj).__name__}")
    if not isinstance(obj.get("cmd"), str):
        raise RequestError('malformed request: needs a string "cmd"')
    return obj


def serve(req: dict[str, Any], handler: Handler) -> dict[str, Any]:
    """The reply to one parsed request (never raises)."""
    try:
        reply = handler(req)
    except RequestError as exc:
        return {"ok": False, "error": str(exc)}
    except Exception as exc:  # noqa: BLE001 - a bug in a handler must not kill the server
        log.exception("control request failed")
        return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}
    return {"ok": True, **reply} if "ok" not in reply else reply


def socket_is_live(path: str) -> bool:
    """Whether a process accepts connections on the Unix socket at `path`."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
    except OSError:
        return False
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
            if not socket_is_live(path):
                os.unlink(path)  # stale: nobody listens
            else:
                raise ControlSocketError(f"another rtctl is listening on {path}")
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


class ControlServer:
    """Serves JSON-line requests on a Unix socket in one thread, with `handler` building replies.

    `gate` (a rtctl.runtime.slack_gate.SlackGate) times the server's work into the loop's sleep; the
    request rate and the duty cycle are bounded (REQUEST_RATE_HZ, DUTY_CYCLE).
    `throttled` counts the pauses the duty cycle imposed, `busy` the requests refused.
    """

    def __init__(self, path: str, handler: Handler, *, gate: Any = None, budget_s: float = 300e-6,
                 rate_hz: float = REQUEST_RATE_HZ, burst: int = REQUEST_BURST,
                 duty: float = DUTY_CYCLE, duty_burst_s: float = DUTY_BURST_S) -> None:
        self.path = path
        self.handler = handler
        self.gate = gate
        self.budget_s = budget_s
        self.requests = 0
        self.busy = 0
        self.throttled = 0
        self.cpu_s = 0.0
        self.rate = TokenBucket(rate_hz, burst)
        self.duty = TokenBucket(duty, duty_burst_s)
        self._sock: socket.socket | None = None
        self._sel = selectors.DefaultSelector()
        self._buffers: dict[socket.socket, bytearray] = {}
        self._active: dict[socket.socket, float] = {}   # last activity (time.monotonic)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def bind(self) -> None:
        """Take the socket (the daemon's instance lock); clients queue until `start()`."""
        if self._sock is None:
            self._sock = bind_unix(self.path)
            self._sock.setblocking(False)
            self._sel.register(self._sock, selectors.EVENT_READ)

    def start(self) -> None:
        """Bind if not yet done, and serve from a thread."""
        self.bind()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="rtctl-control", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        for conn in list(self._buffers):
            self._drop(conn)
        if self._sock is not None:
            try:
                self._sel.unregister(self._sock)
            except (KeyError, ValueError):
                pass
            self._sock.close()
            self._sock = None
            try:
                os.unlink(self.path)
            except OSError:
                pass
        self._sel.close()

    def _run(self) -> None:
        cpu = time.thread_time
        try:
            while not self._stop.is_set():
                pause = self.duty.debt_s()
                if pause > 0.0:   # over the duty cycle: clients wait in the kernel's queues
                    self.throttled += 1
                    if self._stop.wait(min(pause, MAX_THROTTLE_S)):
                        return
                try:
                    events = self._sel.select(timeout=0.2)
                except OSError:
                    return
                # Requests of open connections before a new connection: under the duty cycle
                # the accepts would otherwise outrun the reads, and MAX_CLIENTS would close
                # connections whose request is waiting.
                events.sort(key=lambda ev: ev[0].fileobj is self._sock)
                for key, _ in events:
                    if self.gate is not None:
                        self.gate.wait(self.budget_s)
                    c0 = cpu()
                    if key.fileobj is self._sock:
                        self._accept()
                    elif key.fileobj in self._buffers:   # not dropped by an accept above
                        self._read(key.fileobj)  # type: ignore[arg-type]
                    used = cpu() - c0
                    self.cpu_s += used
                    self.duty.charge(used)
                    if self.duty.tokens < 0.0:
                        break   # the rest are still ready at the next select
        finally:
            log.info("control socket: %d requests served, %d refused busy, %.3f s CPU, "
                     "%d pauses for the duty cycle", self.requests, self.busy, self.cpu_s, self.throttled)

    def _accept(self) -> None:
        assert self._sock is not None
        try:
            conn, _ = self._sock.accept()
        except OSError:
            return
        conn.settimeout(1.0)  # replies are small; a client that does not read is dropped
        if len(self._buffers) >= MAX_CLIENTS:
            self._drop(min(self._active, key=self._active.__getitem__))
        self._buffers[conn] = bytearray()
        self._active[conn] = time.monotonic()
        self._sel.register(conn, selectors.EVENT_READ)

    def _drop(self, conn: socket.socket) -> None:
        self._buffers.pop(conn, None)
        self._active.pop(conn, None)
        try:
            self._sel.unregister(conn)
        except (KeyError, ValueError):
            pass
        conn.close()

    def _read(self, conn: socket.socket) -> None:
        try:
            data = conn.recv(4096)
        except OSError:
            data = b""
        if not data:
            self._drop(conn)
            return
        self._active[conn] = time.monotonic()
        buf = self._buffers[conn]
        buf += data
        while True:
            nl = buf.find(b"\n")
            if nl < 0:
                if len(buf) > MAX_LINE_BYTES:
                    self._send(conn, {"ok": False, "error": f"request longer than {MAX_LINE_BYTES} bytes"})
                    self._drop(conn)
                return
            line = bytes(buf[:nl])
            del buf[:nl + 1]
            if not line.strip():
                continue
            self.requests += 1
            if not self._send(conn, self._reply(line)):
                self._drop(conn)
                return

    def _reply(self, line: bytes) -> dict[str, Any]:
        try:
            req = parse_request(line)
        except RequestError as exc:
            req, error = None, str(exc)
        if (req is None or req["cmd"] not in ALWAYS_SERVED) and not self.rate.take():
            self.busy += 1
            return {"ok": False, "error": f"busy: more than {self.rate.rate:g} requests/s on the control "
                                          "socket; try again later (status and stop always answer)"}
        return {"ok": False, "error": error} if req is None else serve(req, self.handler)

    @staticmethod
    def _send(conn: socket.socket, reply: Mapping[str, Any]) -> bool:
        try:
            conn.sendall(encode(reply))
        except OSError:
            return False
        return True


def request(path: str, obj: Mapping[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one request to the daemon at `path` and return its reply (ControlSocketError if unreachable)."""
    give_up = time.monotonic() + timeout_s
    nap = 0.001
    while True:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(timeout_s)
        try:
            sock.connect(path)
            break
        except BlockingIOError:
            # EAGAIN: the daemon's accept queue is full (a burst of clients); it drains within
            # a few ms, so wait and try again (on a fresh socket) until the timeout.
            sock.close()
            if time.monotonic() + nap > give_up:
                raise ControlSocketError(f"cannot connect to {path}: the daemon's queue stayed full "
                                         f"for {timeout_s:g} s") from None
            time.sleep(nap)
            nap = min(2 * nap, 0.05)
        except OSError as exc:
            sock.close()
            raise ControlSocketError(f"cannot connect to {path}: {exc.strerror or exc} "
                                     "(is `rtctl run` running?)") from None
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
