"""One control request line to its reply: parsing, validation of its shape, and the reply a
handler's result or failure makes (rtctl/daemon/control_socket.py serves them)."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

log = logging.getLogger("rtctl.control")

# An integer literal longer than this is not a number any request needs (JSON allows any).
_MAX_INT_DIGITS = 30

Handler = Callable[[dict[str, Any]], "dict[str, Any] | Future"]


class RequestError(Exception):
    """A request that cannot be served; the message is the reply's one-line "error"."""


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


def serve(req: dict[str, Any], handler: Handler) -> dict[str, Any] | Future:
    """The reply to one parsed request (never raises), or the Future of a reply the handler
    builds elsewhere (a scenario read off the server's thread: `outcome` turns it into one)."""
    try:
        reply = handler(req)
    except Exception as exc:  # noqa: BLE001 - a bug in a handler must not kill the server
        return _error_reply(exc)
    if isinstance(reply, Future):
        return reply
    return {"ok": True, **reply} if "ok" not in reply else reply


def outcome(done: Future) -> dict[str, Any]:
    """The reply a finished Future of a handler holds (never raises)."""
    try:
        reply = done.result()
    except Exception as exc:  # noqa: BLE001
        return _error_reply(exc)
    return {"ok": True, **reply} if "ok" not in reply else reply


def _error_reply(exc: BaseException) -> dict[str, Any]:
    if isinstance(exc, RequestError):
        return {"ok": False, "error": str(exc)}
    log.error("control request failed", exc_info=exc)
    return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}
