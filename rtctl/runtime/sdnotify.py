"""systemd's notify protocol (sd_notify): READY, WATCHDOG, STOPPING, STATUS datagrams.

The daemon sends STATUS= on every state change (`status_for_event`) and with READY=1.

Sends are non-blocking and never raise: outside systemd ($NOTIFY_SOCKET unset) every
call is a no-op. The watchdog interval comes from $WATCHDOG_USEC (honoured only when
$WATCHDOG_PID is unset or names this process).
"""

from __future__ import annotations

import math
import os
import socket
from collections.abc import Mapping


def status_for_event(kind: str, message: str, controller: str) -> str | None:
    """The STATUS= text for a supervisor event (rtctl.runtime.supervisor.Event.kind), None for none.

    `systemctl status rtctl` then shows the lifecycle state in one line: armed, running,
    faulted with its cause, fallback active, stopping.
    """
    if kind == "arm":
        return f"armed: {message or controller}, holding the measured position"
    if kind == "fault":
        return f"faulted: {message}; valve at the safe current until `rtctl ctl reset`"
    if kind == "fallback":
        return f"fallback active: {message}"
    if kind == "reset":
        return f"armed: fault cleared, {controller} holding the measured position"
    if kind == "switch":
        return f"running {controller} ({message})"
    if kind == "reference":
        return f"running {controller}: reference {message}"
    if kind == "stop":
        return "stopping: valve at the safe current"
    return None


class Notifier:
    """One datagram socket to $NOTIFY_SOCKET (abstract namespace when it starts with '@')."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        path = env.get("NOTIFY_SOCKET", "")
        self.address: str | None = ("\0" + path[1:]) if path.startswith("@") else (path or None)
        self.sent = 0
        self.errors = 0
        self._sock: socket.socket | None = None
        if self.address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError:
                self._sock = None
                self.errors += 1
        self.watchdog_interval_s = math.nan
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) * 1e-6

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @property
    def watchdog_enabled(self) -> bool:
        return self.enabled and math.isfinite(self.watchdog_interval_s)

    def notify(self, message: str) -> bool:
        """Send one notification (e.g. "READY=1"); False when not sent."""
        if self._sock is None or self.address is None:
            return False
        try:
            self._sock.sendto(message.encode(), self.address)
        except OSError:
            self.errors += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
