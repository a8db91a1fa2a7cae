"""The control socket: JSON lines over a 0600 Unix socket; malformed requests get an error reply."""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
import time
from concurrent.futures import Future

import pytest

from conftest import shipped_config
from rtctl.daemon.control_socket import (ALWAYS_SERVED, MAX_LINE_BYTES, REQUEST_BURST,
                                         REQUEST_RATE_HZ, ControlServer, ControlSocketError, RequestError,
                                         bind_unix, parse_request, request)
from rtctl.daemon.rate_limit import TokenBucket
from rtctl.daemon.parts import RunOptions
from rtctl.daemon.service import Daemon


class Echo:
    """A handler that records what reached it (what would reach the loop)."""

    def __init__(self) -> None:
        self.seen: list[dict] = []

    def __call__(self, req: dict) -> dict:
        self.seen.append(req)
        if req["cmd"] == "refuse":
            raise RequestError("refused for a reason")
        if req["cmd"] == "bug":
            raise KeyError("oops")
        return {"echo": req, "nan": float("nan")}


@pytest.fixture
def server(tmp_path):
    handler = Echo()
    srv = ControlServer(str(tmp_path / "ctl.sock"), handler)
    srv.start()
    yield srv, handler
    srv.stop()


def _raw(path: str, payload: bytes) -> list[dict]:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(3.0)
        s.connect(path)
        s.sendall(payload)
        s.shutdown(socket.SHUT_WR)
        buf = b""
        while chunk := s.recv(65536):
            buf += chunk
    return [json.loads(line) for line in buf.splitlines()]


def test_socket_is_private_and_answers_json_lines(server):
    srv, handler = server
    mode = os.stat(srv.path).st_mode
    assert stat.S_ISSOCK(mode) and stat.S_IMODE(mode) == 0o600
    reply = request(srv.path, {"cmd": "status"})
    assert reply["ok"] is True and reply["echo"] == {"cmd": "status"} and reply["nan"] is None
    # several requests on one connection, one reply line each, in order
    replies = _raw(srv.path, b'{"cmd": "a"}\n\n{"cmd": "b"}\n')
    assert [r["echo"]["cmd"] for r in replies] == ["a", "b"]


@pytest.mark.parametrize("line, words", [
    (b"not json", "invalid JSON"),
    (b"[1, 2]", "expected a JSON object"),
    (b'{"command": "status"}', 'needs a string "cmd"'),
    (b'{"cmd": 3}', 'needs a string "cmd"'),
    (b"\xff\xfe", "not UTF-8"),
])
def test_malformed_requests_get_an_error_and_never_reach_the_handler(server, line, words):
    srv, handler = server
    (reply,) = _raw(srv.path, line + b"\n")
    assert reply["ok"] is False and words in reply["error"] and "\n" not in reply["error"]
    assert handler.seen == []


def test_refused_and_failing_handlers_reply_with_an_error(server):
    srv, _ = server
    assert request(srv.path, {"cmd": "refuse"}) == {"ok": False, "error": "refused for a reason"}
    reply = request(srv.path, {"cmd": "bug"})
    assert reply["ok"] is False and "internal error: KeyError" in reply["error"]
    assert request(srv.path, {"cmd": "status"})["ok"] is True  # still serving


def test_overlong_request_is_refused(server):
    srv, handler = server
    replies = _raw(srv.path, b"x" * (MAX_LINE_BYTES + 10))
    assert replies[0]["ok"] is False and "longer than" in replies[0]["error"] and handler.seen == []


def test_stale_socket_is_replaced_live_one_is_an_error(tmp_path, server):
    srv, _ = server
    with pytest.raises(ControlSocketError, match="another rtctl is listening"):
        bind_unix(srv.path)
    stale = str(tmp_path / "stale.sock")
    s = bind_unix(stale)
    s.close()  # the file stays, nobody listens
    s2 = bind_unix(stale)
    s2.close()
    (tmp_path / "plain").write_text("x")
    with pytest.raises(ControlSocketError, match="not a socket"):
        bind_unix(str(tmp_path / "plain"))
    with pytest.raises(ControlSocketError, match="too long"):
        bind_unix(str(tmp_path / ("x" * 120)))


def test_client_error_when_nobody_listens(tmp_path):
    with pytest.raises(ControlSocketError, match="cannot connect"):
        request(str(tmp_path / "none.sock"), {"cmd": "status"})


def test_parse_request_keeps_the_fields():
    assert parse_request(b'{"cmd": "switch", "controller": "pid"}') == {"cmd": "switch", "controller": "pid"}


# --- what a flood may cost: the request rate and the duty cycle ---------------------------------

def test_token_bucket_refills_at_its_rate_and_holds_at_most_its_burst():
    t = [0.0]
    b = TokenBucket(10.0, 3, now=lambda: t[0])
    assert [b.take() for _ in range(4)] == [True, True, True, False]
    t[0] = 0.25                                   # 2.5 tokens back
    assert [b.take() for _ in range(3)] == [True, True, False]
    t[0] = 100.0
    assert b.tokens <= 3 and [b.take() for _ in range(4)] == [True, True, True, False]
    b.charge(1.0)                                 # in debt by one token: 0.1 s to pay
    assert b.debt_s() == pytest.approx(0.1)
    t[0] += 0.1001
    assert b.debt_s() == 0.0


def test_a_flood_gets_one_line_busy_replies_and_status_and_stop_still_answer(server):
    """Beyond REQUEST_BURST at once (and REQUEST_RATE_HZ sustained) a request is answered with
    a one-line "busy" error and never reaches the handler; status and stop are always served."""
    srv, handler = server
    n = REQUEST_BURST + 40
    t0 = time.monotonic()
    replies = _raw(srv.path, b'{"cmd": "switch"}\n' * n + b'{"cmd": "status"}\n{"cmd": "stop"}\n')
    elapsed = time.monotonic() - t0
    assert len(replies) == n + 2
    busy = [r for r in replies[:n] if not r["ok"]]
    assert all(r["error"].startswith("busy:") and "\n" not in r["error"] for r in busy)
    # served: the burst plus what the rate refilled while the replies went out
    assert len(busy) >= n - REQUEST_BURST - REQUEST_RATE_HZ * elapsed - 1, (len(busy), elapsed)
    assert srv.busy == len(busy) and len(handler.seen) == n - len(busy) + 2
    assert replies[-2]["ok"] and replies[-2]["echo"] == {"cmd": "status"}
    assert replies[-1]["ok"] and replies[-1]["echo"] == {"cmd": "stop"}
    assert {"status", "stop"} <= ALWAYS_SERVED


def test_the_duty_cycle_bounds_the_servers_cpu_time(tmp_path):
    """A flood of `status` (never refused) whose every reply costs 2 ms of CPU: the control
    thread takes at most its duty cycle of the wall time (plus its burst and one request in
    progress); the flooding clients are slowed instead, and every status still answers. (A
    1 % duty here, so that the bound binds even when a loaded host gives the thread little.)"""
    cost_s, duty, burst_s = 2e-3, 0.01, 4e-3

    def costly(req: dict) -> dict:
        end = time.thread_time() + cost_s
        while time.thread_time() < end:
            pass
        return {}

    srv = ControlServer(str(tmp_path / "ctl.sock"), costly, duty=duty, duty_burst_s=burst_s)
    srv.start()
    answered, errors = [0], []
    try:
        stop = threading.Event()

        def flood() -> None:
            while not stop.is_set():
                try:
                    assert request(srv.path, {"cmd": "status"}, timeout_s=10.0)["ok"]
                    answered[0] += 1
                except (ControlSocketError, AssertionError) as exc:
                    errors.append(repr(exc))

        clients = [threading.Thread(target=flood) for _ in range(3)]
        t0, c0 = time.monotonic(), srv.cpu_s
        for c in clients:
            c.start()
        time.sleep(2.0)
        stop.set()
        for c in clients:
            c.join(15)
        wall, cpu = time.monotonic() - t0, srv.cpu_s - c0
    finally:
        srv.stop()
    assert not errors, errors[:3]
    # unbounded, three clients keep the thread busy: ~100 % of a core, 500 replies a second
    assert cpu <= duty * wall + burst_s + 2 * cost_s, (cpu, wall, answered[0])
    assert srv.throttled > 0 and answered[0] >= 0.5 * duty * wall / cost_s, (answered[0], srv.throttled)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    """A daemon built but not running: validation happens before anything is posted to the loop."""
    path = tmp_path_factory.mktemp("d") / "d.sock"
    return Daemon(shipped_config(), RunOptions(socket_path=str(path), serve=False))


@pytest.mark.parametrize("req, words", [
    ({"cmd": "warp"}, "unknown cmd 'warp'"),
    ({"cmd": "status", "x": 1}, "unknown key 'x'"),
    ({"cmd": "switch"}, '"controller" must be one of'),
    ({"cmd": "switch", "controller": "lqr"}, '"controller" must be one of'),
    ({"cmd": "reference"}, 'exactly one of "position_mm" or "scenario"'),
    ({"cmd": "reference", "position_mm": 10, "scenario": "step"}, "exactly one of"),
    ({"cmd": "reference", "position_mm": "ten"}, "must be a number"),
    ({"cmd": "reference", "position_mm": 80.0}, "outside the stroke 0..75 mm"),
    # issue 22 row 15: inside a soft zone the clip holds the current and the PID winds up
    ({"cmd": "reference", "position_mm": 0.0}, "lies in a soft zone; the usable stroke is 1.5..73.5 mm"),
    ({"cmd": "reference", "position_mm": 75.0}, "lies in a soft zone"),
    ({"cmd": "reference", "position_mm": 1.49}, "lies in a soft zone"),
    ({"cmd": "reset"}, "not in fault"),
])
def test_daemon_rejects_bad_requests_before_the_loop(daemon, req, words):
    sup = daemon.supervisor
    initial = sup._reference  # the start-up hold, posted at construction
    with pytest.raises(RequestError) as e:
        daemon.requests.handle(req)
    assert words in str(e.value) and "\n" not in str(e.value)
    assert sup._switch is None and sup._reset is None and sup._reference is initial


@pytest.mark.process
def test_daemon_refuses_an_unknown_scenario_from_the_readers_child(daemon):
    """A scenario is read in a child process (rtctl/daemon/scenario_reader.py): the handler's
    Future holds the refusal, and nothing reaches the loop."""
    sup = daemon.supervisor
    initial = sup._reference
    reply = daemon.requests.handle({"cmd": "reference", "scenario": "no-such"})
    assert isinstance(reply, Future)
    with pytest.raises(RequestError, match="unknown scenario 'no-such'"):
        reply.result(timeout=60)
    assert sup._reference is initial


def test_daemon_status_fields(daemon):
    st = daemon.status()
    for key in ("controller", "state", "cycles", "overruns", "latency_us", "position_mm", "current_ma",
                "fault", "faults", "device_faults", "telemetry"):
        assert key in st
    assert st["controller"] == "pid" and st["state"] == "configured" and st["cycles"] == 0
    assert set(st["latency_us"]) >= {"p50", "p99", "p99.9", "max"}
