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

import logging
import os
import selectors
import socket
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from typing import Any

from rtctl.daemon.rate_limit import TokenBucket
from rtctl.daemon.replies import Handler, RequestError, outcome, parse_request, serve
from rtctl.daemon.unix_socket import (LISTEN_BACKLOG, ControlSocketError, bind_unix, encode, request,
                                      socket_is_live)

__all__ = ["ALWAYS_SERVED", "LISTEN_BACKLOG", "MAX_LINE_BYTES", "ControlServer", "ControlSocketError",
           "Handler", "RequestError", "bind_unix", "encode", "outcome", "parse_request", "request", "serve",
           "socket_is_live"]

log = logging.getLogger("rtctl.control")

MAX_LINE_BYTES = 64 * 1024
# Open connections served at once; a new one beyond this closes the least recently active
# (idle or half-open clients cannot lock `status` and `stop` out).
MAX_CLIENTS = 32
UNREAD_TIMEOUT_S = 1.0
"""A reply the kernel would not take (the client's socket buffer full: it sends and never
reads) for this long drops the client. Replies are sent without blocking and a client is
served its next request only once its last reply is taken, so such a client costs the
server no wait and no memory beyond one reply; a reading client takes a reply within
microseconds of the loop's sleep, and a second is the old blocking send's timeout."""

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
PENDING_POLL_S = 0.01
"""How often a reply built off the server's thread (a scenario being read) is looked for:
a hundredth of a second on a request that takes ~0.3 s or more."""
MAX_THROTTLE_S = 0.5
"""Longest pause the duty cycle imposes at once (one very costly request must not stall the
server for longer)."""



class _Conn:
    """One client: what it sent that is not served yet, what it was sent that it has not taken."""

    __slots__ = ("sock", "inbuf", "outbuf", "active_s", "unread_since", "eof", "closing", "events", "pending")

    def __init__(self, sock: socket.socket, now_s: float) -> None:
        self.sock = sock
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.active_s = now_s          # last request or reply
        self.unread_since = 0.0        # when the kernel first left part of a reply with us
        self.eof = False               # the client shut its side: serve what it sent, then close
        self.closing = False           # close once the reply in outbuf is taken
        self.events = 0                # what the selector watches for it
        self.pending: Future | None = None   # a reply being built off the server's thread

    def has_line(self) -> bool:
        return b"\n" in self.inbuf

    def servable(self) -> bool:
        """A request is waiting and the client took its last reply."""
        return not self.outbuf and not self.closing and self.pending is None and self.has_line()

    def wanted(self) -> int:
        if self.outbuf:
            return selectors.EVENT_WRITE
        if self.eof or self.closing or self.pending is not None or self.has_line():
            return 0       # nothing to read until the waiting request is served
        return selectors.EVENT_READ


def _eviction_order(conn: _Conn) -> tuple[int, float]:
    """Who goes first when a newcomer needs a slot: a client leaving a reply unread (the
    longest first), one pipelining requests (the most bytes waiting first), an idle or
    half-open one (the least recently active), and last a client with one request waiting:
    a newcomer sends one request and reads its reply, and is never closed for a flood."""
    if conn.outbuf:
        return 0, conn.unread_since
    waiting = conn.inbuf.count(b"\n")
    if waiting > 1:
        return 1, -float(len(conn.inbuf))
    return (3 if waiting else 2), conn.active_s


class ControlServer:
    """Serves JSON-line requests on a Unix socket in one thread, with `handler` building replies.

    Nothing blocks: replies are sent as far as the client's socket buffer takes them, and
    every client is served one request a round, in turn, so pipelining clients that never
    read cannot lock out a newcomer's `status` or `stop` (UNREAD_TIMEOUT_S, MAX_CLIENTS).
    `gate` (a rtctl.runtime.slack_gate.SlackGate) times the server's work into the loop's
    sleep; the request rate and the duty cycle are bounded (REQUEST_RATE_HZ, DUTY_CYCLE).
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
        self._conns: dict[socket.socket, _Conn] = {}
        self._turn = 0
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
        for conn in list(self._conns.values()):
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
        try:
            while not self._stop.is_set():
                pause = self.duty.debt_s()
                if pause > 0.0:   # over the duty cycle: clients wait in the kernel's queues
                    self.throttled += 1
                    if self._stop.wait(min(pause, MAX_THROTTLE_S)):
                        return
                try:
                    events = self._sel.select(timeout=self._select_timeout())
                except OSError:
                    return
                self._charged(self._io, events)
                self._charged(self._complete_pending)
                self._serve_round()
                self._drop_unread()
        finally:
            log.info("control socket: %d requests served, %d refused busy, %.3f s CPU, "
                     "%d pauses for the duty cycle", self.requests, self.busy, self.cpu_s, self.throttled)

    def _charged(self, work: Callable[..., None], *args: Any) -> None:
        """Run `work`, its CPU time charged to the duty cycle."""
        c0 = time.thread_time()
        work(*args)
        used = time.thread_time() - c0
        self.cpu_s += used
        self.duty.charge(used)

    def _select_timeout(self) -> float:
        if any(c.servable() for c in self._conns.values()):
            return 0.0
        if any(c.pending is not None for c in self._conns.values()):
            return PENDING_POLL_S
        waits = [c.unread_since + UNREAD_TIMEOUT_S - time.monotonic() for c in self._conns.values() if c.outbuf]
        return max(0.0, min([0.2, *waits]))

    def _io(self, events: list[tuple[selectors.SelectorKey, int]]) -> None:
        """Accept, read and write what the selector found ready (cheap: no request is served here)."""
        for key, mask in events:
            if key.fileobj is self._sock:
                self._accept()
                continue
            conn = key.data
            if conn is None or conn.sock not in self._conns:
                continue   # dropped by an accept above
            if mask & selectors.EVENT_WRITE:
                self._flush(conn)
            elif mask & selectors.EVENT_READ:
                self._recv(conn)

    def _serve_round(self) -> None:
        """One request of each client that has one waiting, starting one client further each
        round; clients with a single request waiting before those pipelining several."""
        ready = [c for c in self._conns.values() if c.servable()]
        if not ready:
            return
        self._turn = (self._turn + 1) % len(ready)
        ready = ready[self._turn:] + ready[:self._turn]
        ready.sort(key=lambda c: c.inbuf.count(b"\n", 0, MAX_LINE_BYTES) > 1)   # stable: the turn kept
        for conn in ready:
            if self.gate is not None:
                self.gate.wait(self.budget_s)
            self._charged(self._serve_one, conn)
            if self.duty.tokens < 0.0:
                break   # the rest wait for the next round

    def _serve_one(self, conn: _Conn) -> None:
        nl = conn.inbuf.find(b"\n")
        line = bytes(conn.inbuf[:nl])
        del conn.inbuf[:nl + 1]
        if line.strip():
            self.requests += 1
            reply = self._reply(line)
            if isinstance(reply, Future):
                conn.pending = reply   # served meanwhile: nothing more is read from this client
            else:
                self._send(conn, reply)
        self._settle(conn)

    def _complete_pending(self) -> None:
        for conn in [c for c in self._conns.values() if c.pending is not None and c.pending.done()]:
            reply, conn.pending = outcome(conn.pending), None   # type: ignore[arg-type]
            self._send(conn, reply)

    def _accept(self) -> None:
        assert self._sock is not None
        try:
            sock, _ = self._sock.accept()
        except OSError:
            return
        sock.setblocking(False)
        if len(self._conns) >= MAX_CLIENTS:
            self._drop(min(self._conns.values(), key=_eviction_order))
        conn = _Conn(sock, time.monotonic())
        self._conns[sock] = conn
        self._settle(conn)

    def _settle(self, conn: _Conn) -> None:
        """Watch for what the client's state needs next; close it when it is done."""
        if conn.sock not in self._conns:
            return
        if not conn.outbuf and (conn.closing or (conn.eof and not conn.has_line())):
            self._drop(conn)
            return
        want = conn.wanted()
        if want == conn.events:
            return
        if conn.events:
            self._sel.unregister(conn.sock)
        if want:
            self._sel.register(conn.sock, want, conn)
        conn.events = want

    def _drop(self, conn: _Conn) -> None:
        if self._conns.pop(conn.sock, None) is not None and conn.events:
            try:
                self._sel.unregister(conn.sock)
            except (KeyError, ValueError):
                pass
        conn.events = 0
        conn.sock.close()

    def _drop_unread(self) -> None:
        now = time.monotonic()
        for conn in [c for c in self._conns.values() if c.outbuf and now - c.unread_since > UNREAD_TIMEOUT_S]:
            self._drop(conn)

    def _recv(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            conn.eof = True
        else:
            conn.active_s = time.monotonic()
            conn.inbuf += data
            if not conn.has_line() and len(conn.inbuf) > MAX_LINE_BYTES:
                self._send(conn, {"ok": False, "error": f"request longer than {MAX_LINE_BYTES} bytes"})
                conn.closing = True
        self._settle(conn)

    def _reply(self, line: bytes) -> dict[str, Any] | Future:
        try:
            req = parse_request(line)
        except RequestError as exc:
            req, error = None, str(exc)
        if (req is None or req["cmd"] not in ALWAYS_SERVED) and not self.rate.take():
            self.busy += 1
            return {"ok": False, "error": f"busy: more than {self.rate.rate:g} requests/s on the control "
                                          "socket; try again later (status and stop always answer)"}
        return {"ok": False, "error": error} if req is None else serve(req, self.handler)

    def _send(self, conn: _Conn, reply: Mapping[str, Any]) -> None:
        """Queue the reply and hand the kernel what it takes now (the rest when it is writable)."""
        if not conn.outbuf:
            conn.unread_since = time.monotonic()
        conn.outbuf += encode(reply)
        conn.active_s = time.monotonic()
        self._flush(conn)

    def _flush(self, conn: _Conn) -> None:
        try:
            n = conn.sock.send(conn.outbuf)
        except BlockingIOError:
            n = 0
        except OSError:   # the client went away: nothing more to send it
            conn.outbuf.clear()
            conn.closing = True
            n = 0
        del conn.outbuf[:n]
        self._settle(conn)
