"""The live stream's destination, as a numeric address found once before the run.

`socket.sendto` with a host name looks the name up at every datagram, in the writer's
thread: an unresolvable name made each send wait for the resolver (seconds), the ring
filled, rows were lost and the daemon's exit waited on the lookups. The name is resolved
here, once, before anything runs, and the writer sends to the address found.
"""

from __future__ import annotations

import socket
import threading

from rtctl.core.schema import ConfigError

RESOLVE_TIMEOUT_S = 2.0
"""The longest a start waits on the name lookup. A numeric address, /etc/hosts or a cached
name answers in milliseconds; a resolver that does not answer retries for 5 s a server
(glibc's default `timeout:5 attempts:2`), which a daemon's start must not wait for: past
this the start is refused (exit 2) with advice to give a numeric address."""


def udp_target(host: str, port: int, timeout_s: float = RESOLVE_TIMEOUT_S) -> tuple[str, int]:
    """(numeric address, port) for `host`; ConfigError (one line) when it does not resolve in time."""
    what = f"telemetry.udp.host {host!r}"
    try:   # a numeric address: no lookup at all
        info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM, flags=socket.AI_NUMERICHOST)
        return info[0][4][0], port
    except (socket.gaierror, UnicodeError, ValueError):
        pass
    found: list[object] = []

    def lookup() -> None:
        try:
            found.append(socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM))
        except (OSError, UnicodeError, ValueError) as exc:
            found.append(exc)

    worker = threading.Thread(target=lookup, name="rtctl-resolve", daemon=True)  # left to finish alone
    worker.start()
    worker.join(timeout_s)
    if not found:
        raise ConfigError(f"{what}: the name lookup gave no answer within {timeout_s:g} s; "
                          "give a numeric address")
    result = found[0]
    if isinstance(result, BaseException):
        why = getattr(result, "strerror", None) or result
        raise ConfigError(f"{what}: cannot resolve: {why}")
    return result[0][4][0], port   # type: ignore[index]
