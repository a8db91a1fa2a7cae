"""The control socket under attack while the daemon's loop runs, and the daemon's faults.

A `rtctl run` on the loopback plant in real time is fed, over its control socket, random
bytes, JSON of every shape, huge and deeply nested values, byte-by-byte writers, clients
that never finish a line and a burst of 50 clients at once. Every reply must be one line
holding a JSON object with a boolean "ok"; `status` and `stop` must always answer; and the
loop must keep its rate: the share of missed deadlines while it is attacked may exceed the
share measured in a quiet window of the same run by no more than what the host's jitter in
that window explains (the helpers are gated into the loop's sleep, rtctl.runtime.slack_gate.SlackGate, so
the requests themselves must not cost deadlines).

Regression tests of issue 11: rows 1 (a scenario that is a device or a FIFO), 3 (a second
daemon on the same socket leaves the first one's log alone), 4 (exit 3 on a lost link, 4
after a fault, status and systemd STATUS= show the fault and the current actually
commanded), 5 (no reference while faulted), 10 (a 5000-digit set-point), 12 (50 clients at
once).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import CONFIGS, ROOT, daemon_config, examples, hostile, run_cli, wait_daemon_running
from rtctl.daemon.control_socket import ControlSocketError, request

HOSTILE = settings(max_examples=examples(100))
QUIET_S = 1.0          # the baseline window
REPLY_TIMEOUT_S = 5.0


# `python -m rtctl ARGS` with its address space limited to 2 GB: a daemon that reads a device
# without bound must fail, not fill the machine's memory. (A re-exec, not preexec_fn, which is
# unsafe in a process with threads.)
LIMITED = [sys.executable, "-c", "import os, resource, sys; resource.setrlimit(resource.RLIMIT_AS, "
           "(2 << 30, 2 << 30)); os.execv(sys.executable, [sys.executable, '-m', 'rtctl', *sys.argv[1:]])"]


class Daemon:
    """`rtctl run` in a subprocess, with a NOTIFY_SOCKET listener."""

    def __init__(self, tmp: Path, *extra: str, config: Path | None = None) -> None:
        self.sock = tmp / "ctl.sock"
        self.log = tmp / "run.csv"
        self.err = tmp / "stderr.txt"
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(tmp / "notify.sock"))
        self.notify.settimeout(0.2)
        self.messages: list[str] = []
        self._listen = True
        threading.Thread(target=self._pump, daemon=True).start()
        env = dict(os.environ, NOTIFY_SOCKET=str(tmp / "notify.sock"))
        env.pop("WATCHDOG_USEC", None)
        with open(self.err, "w") as ferr:
            self.proc = subprocess.Popen(
                [*LIMITED, "run", "--config", str(config or daemon_config(tmp)),
                 "--socket", str(self.sock), "--log", str(self.log), *extra],
                cwd=ROOT, env=env, stderr=ferr, stdout=subprocess.DEVNULL)
        try:
            self.wait_up()
        except BaseException:
            self.close()
            raise

    def _pump(self) -> None:
        while self._listen:
            try:
                self.messages.append(self.notify.recv(4096).decode())
            except (TimeoutError, OSError):
                pass

    def wait_up(self, timeout_s: float = 30.0) -> dict:
        return wait_daemon_running(self.sock, self.proc, timeout_s, why=self.err.read_text)

    def status(self) -> dict:
        return request(str(self.sock), {"cmd": "status"}, timeout_s=REPLY_TIMEOUT_S)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._listen = False
        self.notify.close()


def one_reply(sock_path: Path, payload: bytes, timeout_s: float = REPLY_TIMEOUT_S) -> list[dict]:
    """Send raw bytes (ending in a newline) and read the replies: one per non-blank line (a
    line over the server's limit ends the connection after its error reply)."""
    lines = [ln for ln in payload.split(b"\n")[:-1] if ln.strip()]
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(sock_path))
        s.sendall(payload)
        buf = b""
        replies: list[dict] = []
        while len(replies) < len(lines):
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                replies.append(json.loads(line.decode("utf-8")))  # one well-formed JSON line each
    return replies


def assert_well_formed(reply: dict) -> None:
    assert isinstance(reply, dict) and isinstance(reply.get("ok"), bool), reply
    if not reply["ok"]:
        assert isinstance(reply.get("error"), str) and "\n" not in reply["error"], reply
        assert "internal error" not in reply["error"], reply


def missed_share(a: dict, b: dict) -> tuple[float, int]:
    slots = (b["cycles"] - a["cycles"]) + (b["overruns"] - a["overruns"])
    return (b["overruns"] - a["overruns"]) / max(slots, 1), slots


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    d = Daemon(tmp_path_factory.mktemp("hostile"))
    yield d
    d.close()


# --- the fuzz ------------------------------------------------------------------------------------

JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**40), 10**40) | st.floats(allow_nan=False)
    | st.text(max_size=40),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=30)
COMMANDS = st.sampled_from(["status", "switch", "reference", "reset", "nope", "", "STATUS"])
REQUEST = st.one_of(
    st.binary(max_size=300).map(lambda b: b.replace(b"\n", b" ") + b"\n"),         # random bytes
    JSON.map(lambda v: json.dumps(v).encode() + b"\n"),                              # any JSON
    st.fixed_dictionaries({"cmd": COMMANDS}, optional={
        "controller": JSON | st.sampled_from(["pid", "smc-sob", "smc-sdob"]),
        "position_mm": JSON | st.floats(-1e308, 1e308) | st.sampled_from([20.0, 37.5, 50.0]),
        "scenario": JSON | st.sampled_from(["/dev/zero", "/dev/null", "/etc", "nope", "step" * 1000]),
        "extra": JSON}).map(lambda v: json.dumps(v).encode() + b"\n"),               # near-valid
    st.integers(1, 20_000).map(lambda n: b"[" * n + b"]" * n + b"\n"),                # deep
    st.integers(5_000, 60_000).map(lambda n: b'{"cmd":"reference","position_mm":' + b"9" * n + b"}\n"),
    st.integers(1, 3).map(lambda n: b'{"cmd":"status","x":"' + b"a" * (70_000 * n) + b'"}\n'),  # too long
)


@HOSTILE
@given(payload=REQUEST)
def test_fuzz_requests_while_the_loop_runs(daemon, payload):
    with hostile("control socket: one request per connection"):
        for reply in one_reply(daemon.sock, payload):
            assert_well_formed(reply)


def test_the_loop_kept_its_rate_through_the_fuzz(daemon):
    """Quiet window vs an attacked window of the same length in the same run: one client
    sending requests as fast as it can. The server's request rate and duty cycle are bounded
    (rtctl.daemon.control_socket.REQUEST_RATE_HZ, DUTY_CYCLE), so the flood slows its client and
    gets "busy" replies instead of costing the loop its deadlines."""
    a = daemon.status()
    time.sleep(QUIET_S)
    b = daemon.status()
    quiet, slots_q = missed_share(a, b)
    stop = threading.Event()
    sent = [0]

    def attack() -> None:
        junk = [b"\xff\xfe garbage\n", b'{"cmd":"status"}\n', b"[" * 5000 + b"\n",
                b'{"cmd":"reference","position_mm":' + b"9" * 5000 + b"}\n", b'{"cmd":"switch","controller":7}\n']
        while not stop.is_set():
            for r in one_reply(daemon.sock, junk[sent[0] % len(junk)]):
                assert_well_formed(r)
            sent[0] += 1

    th = threading.Thread(target=attack, daemon=True)
    th.start()
    time.sleep(QUIET_S)
    c = daemon.status()
    stop.set()
    th.join(10)
    attacked, slots_a = missed_share(b, c)
    with hostile("control socket: loop rate under attack"):
        assert sent[0] > 20, sent[0]
        # The slots elapsed are the wall time: the loop ran the whole window.
        rate = daemon.status()["rate_hz"]
        assert slots_a >= 0.9 * QUIET_S * rate, slots_a
        # Missed deadlines: at most twice the quiet window's share plus one missed slot in a
        # hundred (the host's jitter comes in bursts; two windows of 1 s see different ones).
        assert attacked <= 2.0 * quiet + 0.01, (quiet, attacked, sent[0])
        assert c["state"] == "running" and c["fault"] is None, c


def test_slow_and_half_open_clients_do_not_lock_status_out(daemon):
    with hostile("control socket: slow and half-open clients"):
        idle = []
        for _ in range(40):   # more than the server's MAX_CLIENTS, never finishing a line
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(daemon.sock))
            s.sendall(b'{"cmd": "sta')
            idle.append(s)
        half = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        half.connect(str(daemon.sock))
        half.sendall(b'{"cmd":"status"}')
        half.shutdown(socket.SHUT_WR)          # half-open: the line never ends
        slow = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        slow.settimeout(REPLY_TIMEOUT_S)
        slow.connect(str(daemon.sock))
        for byte in b'{"cmd": "status"}\n':    # byte by byte
            slow.send(bytes([byte]))
            time.sleep(0.002)
        assert_well_formed(json.loads(slow.makefile("rb").readline()))
        t0 = time.monotonic()
        st = daemon.status()
        assert st["ok"] and time.monotonic() - t0 < 1.0
        for s in (*idle, half, slow):
            s.close()


def test_fifty_clients_at_once(daemon):
    """Row 12: 50 `status` requests started together all get their reply."""
    with hostile("control socket: 50 clients at once"):
        go = threading.Barrier(50)
        errors: list[str] = []

        def client() -> None:
            go.wait()
            try:
                assert request(str(daemon.sock), {"cmd": "status"}, timeout_s=10.0)["ok"]
            except (ControlSocketError, AssertionError) as exc:
                errors.append(str(exc))

        threads = [threading.Thread(target=client) for _ in range(50)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert not errors, errors[:3]


def test_scenario_that_is_a_device_or_a_fifo(daemon, tmp_path):
    """Row 1: refused at once with one line; status answers right after."""
    fifo = tmp_path / "ref.yaml"
    os.mkfifo(fifo)
    for target in ("/dev/zero", str(fifo)):
        with hostile("control socket: scenario path is a device"):
            t0 = time.monotonic()
            proc = run_cli("ctl", "--socket", str(daemon.sock), "reference", "--scenario", target, timeout=30)
            assert proc.returncode == 2 and "not a regular file" in proc.stderr, proc.stderr
            st = daemon.status()
            assert st["ok"] and time.monotonic() - t0 < 10.0


def test_a_5000_digit_set_point_is_a_malformed_request(daemon):
    """Row 10."""
    with hostile("control socket: 5000-digit set-point"):
        (reply,) = one_reply(daemon.sock, b'{"cmd":"reference","position_mm":' + b"9" * 5000 + b"}\n")
        assert not reply["ok"] and reply["error"].startswith("malformed request"), reply
        assert "Traceback" not in daemon.err.read_text()


def test_a_second_daemon_leaves_the_first_ones_log_alone(daemon, tmp_path):
    """Row 3: the socket is taken before the log is opened, so the refused second daemon
    never truncates the live log."""
    before = daemon.log.read_bytes()[:4096]
    size = daemon.log.stat().st_size
    proc = run_cli("run", "--socket", str(daemon.sock), "--log", str(daemon.log), "--duration-s", "1", timeout=60)
    assert proc.returncode == 2 and "another rtctl is listening" in proc.stderr, proc.stderr
    time.sleep(0.3)
    after = daemon.log.read_bytes()
    assert after[:4096] == before and len(after) >= size and b"\0" not in after[:size]


def test_stop_answers_last(daemon):
    with hostile("control socket: stop"):
        assert request(str(daemon.sock), {"cmd": "stop"}, timeout_s=REPLY_TIMEOUT_S)["ok"]
        assert daemon.proc.wait(timeout=20) == 0
        assert "Traceback" not in daemon.err.read_text()


# --- faults: rows 4 and 5 -----------------------------------------------------------------------

def stall(proc: subprocess.Popen, seconds: float) -> None:
    """Stop the daemon for `seconds`: its loop then misses more deadlines than the trip (100 periods) allows."""
    proc.send_signal(signal.SIGSTOP)
    time.sleep(seconds)
    proc.send_signal(signal.SIGCONT)


def wait_state(d: Daemon, state: str, timeout_s: float = 10.0) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = d.status()
        if st["state"] == state:
            return st
        time.sleep(0.05)
    raise AssertionError(f"state {state!r} not reached: {st}")


def test_a_faulted_daemon_refuses_references_shows_the_fault_and_exits_4(tmp_path):
    d = Daemon(tmp_path, config=daemon_config(tmp_path, host_stall_ms=100.0))
    try:
        assert request(str(d.sock), {"cmd": "reference", "position_mm": 50.0})["ok"]
        time.sleep(0.3)                      # moving: a current is flowing
        stall(d.proc, 0.6)
        st = wait_state(d, "fault")
        assert "overrun" in st["fault"] and st["current_ma"] == 0.0, st   # the safe current
        r = request(str(d.sock), {"cmd": "reference", "position_mm": 30.0})
        assert not r["ok"] and "faulted" in r["error"], r
        time.sleep(0.3)
        assert d.status()["reference_mm"] == st["reference_mm"]           # nothing moved
        assert any(m.startswith("STATUS=faulted") for m in d.messages), d.messages
        assert request(str(d.sock), {"cmd": "reset"})["ok"]              # the feedback is healthy
        wait_state(d, "running")
        stall(d.proc, 0.6)
        wait_state(d, "fault")
        assert request(str(d.sock), {"cmd": "stop"})["ok"]
        assert d.proc.wait(timeout=20) == 4
    finally:
        d.close()


def test_a_lost_link_ends_the_daemon_with_exit_3(tmp_path):
    from support.dsp import DspProcess

    cfg = tmp_path / "serial.yaml"
    cfg.write_text(yaml.safe_dump({"extends": str(CONFIGS / "serial-dsp.yaml"),
                                   # a loaded host delays frames: only the link loss may end this run
                                   "envelope": {"host_stall_ms": 1000.0}}))
    with DspProcess("--config", str(CONFIGS / "serial-dsp.yaml"), "--transport", "serial", "--port", "pty",
                    "--initial-position-mm", "30") as dsp:
        d = Daemon(tmp_path, "--port", dsp.port, config=cfg)
        try:
            dsp.proc.kill()
            dsp.proc.wait()
            assert d.proc.wait(timeout=20) == 3
            err = d.err.read_text()
            assert "link lost" in err and "Traceback" not in err, err
        finally:
            d.close()


# --- row 15: start-up ---------------------------------------------------------------------------

def test_a_request_queued_during_start_up_waits_for_the_first_cycles(tmp_path):
    """The request is sent the moment the socket exists, before the loop runs. The daemon takes
    the socket first (its instance lock) but serves it only from cycle START_CYCLES on, so the
    request's work (loading a scenario) never competes with the loop's first cycles."""
    from rtctl.daemon.housekeeping import START_CYCLES

    sock, log = tmp_path / "s.sock", tmp_path / "r.csv"
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(daemon_config(tmp_path)),
                             "--socket", str(sock), "--log", str(log), "--duration-s", "2"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        end = time.monotonic() + 30
        while not sock.exists():
            assert time.monotonic() < end and proc.poll() is None
            time.sleep(0.0005)
        reply = None
        while reply is None:
            try:
                reply = request(str(sock), {"cmd": "reference", "scenario": "tracking"}, timeout_s=10.0)
            except ControlSocketError:   # bound but not yet listening: a few microseconds
                time.sleep(0.0005)
        assert reply["ok"] and reply["cycle"] >= START_CYCLES, reply
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_huge_and_deep_json_is_a_malformed_request_not_an_internal_error():
    """Row 10 at the parser: a 5000-digit integer and 20000-deep nesting are malformed requests
    (Python's json raised ValueError / RecursionError there, which came out as internal errors
    with a traceback in the daemon's log)."""
    from rtctl.daemon.control_socket import RequestError, parse_request

    for line in (b'{"cmd":"reference","position_mm":' + b"9" * 5000 + b"}", b"[" * 20000 + b"]" * 20000):
        with hostile("control socket: parser, huge and deep"):
            with pytest.raises(RequestError, match="^malformed request"):
                parse_request(line)
