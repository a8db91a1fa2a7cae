"""The control socket against clients that never read, another user's socket, and scenario
requests that cost more than the daemon can give.

Regression tests of issue 22, rows 5 (32 clients pipelining `status` and never reading
locked `status` and `stop` out for ~35 s), 6 (an alias-bomb scenario wedged the socket and
grew the daemon's memory), 7 (a 1.4 MB scenario parsed for ~20 s in the control thread
faulted the loop), 8 (a 2000-component multisine faulted the daemon) and 11 (EACCES on
another user's live socket was read as "stale" and the socket unlinked).
"""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import CONFIGS, ROOT, daemon_config, hostile, run_cli, wait_daemon_running
from rtctl.daemon.control_socket import (DUTY_CYCLE, MAX_CLIENTS, MAX_THROTTLE_S, ControlServer,
                                         ControlSocketError, bind_unix, request)


class Flood:
    """`n` clients, each pipelining `line` as fast as its socket takes it and never reading a
    reply; a client the daemon drops connects again at once (as an attacker would)."""

    def __init__(self, path: Path, n: int, line: bytes = b'{"cmd":"status"}\n') -> None:
        self.path, self.payload = str(path), line * 64
        self.stop = threading.Event()
        self.sent = [0] * n
        self.threads = [threading.Thread(target=self._client, args=(i,), daemon=True) for i in range(n)]
        for t in self.threads:
            t.start()

    def _client(self, i: int) -> None:
        while not self.stop.is_set():
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.connect(self.path)
                s.setblocking(False)
                while not self.stop.is_set():
                    try:
                        self.sent[i] += s.send(self.payload)
                    except BlockingIOError:
                        time.sleep(0.001)
            except OSError:
                time.sleep(0.001)   # dropped (or the queue full): again
            finally:
                s.close()

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(5)


def timed_status(path: Path, timeout_s: float) -> float:
    t0 = time.monotonic()
    reply = request(str(path), {"cmd": "status"}, timeout_s=timeout_s)
    assert reply["ok"], reply
    return time.monotonic() - t0


def test_status_and_stop_answer_through_32_pipelining_clients_that_never_read(tmp_path):
    """Row 5. The design's promise: a newcomer's request is served within one round, a round
    being one request of each of at most MAX_CLIENTS + 1 clients at the duty cycle's share of
    the CPU (a reply's cost `c` over DUTY_CYCLE of wall time), plus the longest throttle pause.
    `c` is this run's quiet `status` round trip (an upper bound: it includes the client's
    side); the bound is then (MAX_CLIENTS + 1) c / DUTY_CYCLE + MAX_THROTTLE_S, the jitter
    of the quiet window included. Before the fix a client that did not read held the server
    in a blocking send for 1 s each: `status` timed out for ~35 s."""
    sock = tmp_path / "ctl.sock"
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(daemon_config(tmp_path)),
                             "--socket", str(sock)], cwd=ROOT, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)
    flood = None
    try:
        wait_daemon_running(sock, proc, 30.0)
        quiet = [timed_status(sock, 5.0) for _ in range(10)]
        c = max(quiet)
        bound_s = (MAX_CLIENTS + 1) * c / DUTY_CYCLE + MAX_THROTTLE_S
        flood = Flood(sock, 32)
        time.sleep(1.0)      # every client's socket buffer full by now
        with hostile("control socket: 32 pipelining clients that never read"):
            loud = [timed_status(sock, 10.0 * bound_s) for _ in range(10)]
            print(f"status: quiet median {statistics.median(quiet) * 1e3:.2f} ms max {c * 1e3:.2f} ms; "
                  f"under the flood median {statistics.median(loud) * 1e3:.1f} ms max {max(loud) * 1e3:.1f} ms; "
                  f"bound {bound_s * 1e3:.0f} ms; {sum(flood.sent)} bytes of requests sent")
            assert max(loud) <= bound_s, (loud, bound_s)
            t0 = time.monotonic()
            assert request(str(sock), {"cmd": "stop"}, timeout_s=10.0 * bound_s)["ok"]
            assert time.monotonic() - t0 <= bound_s
        flood.close()
        _, err = proc.communicate(timeout=30)
        assert proc.returncode in (0, 4) and "Traceback" not in err, err
    finally:
        if flood is not None:
            flood.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _as_other_user(uid: int, work) -> int:
    """Run `work()` in a forked child as user `uid`: its exit code (0 when `work` returned True)."""
    pid = os.fork()
    if pid == 0:   # pragma: no cover - the child
        code = 3
        try:
            os.setgid(uid)
            os.setuid(uid)
            code = 0 if work() else 1
        finally:
            os._exit(code)
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def test_a_socket_that_refuses_access_is_never_taken_for_stale(tmp_path):
    """Row 11: a live socket the caller may not connect to (EACCES: another user's daemon, the
    path in a 0777 directory) is left alone and the second daemon refused; only a refused
    connection means stale. As root, the second daemon is a real second user (a child that
    drops to `nobody`); otherwise the socket is made unconnectable for its own user (mode 0)."""
    shared = Path(os.environ.get("TMPDIR", "/tmp")) / f"rtctl-shared-{os.getpid()}"
    shared.mkdir(mode=0o777)
    shared.chmod(0o777)
    path = shared / "ctl.sock"
    first = ControlServer(str(path), lambda req: {"who": "first"})
    first.start()
    try:
        with hostile("control socket: EACCES on another user's socket"):
            if os.geteuid() == 0:
                def second() -> bool:
                    try:
                        bind_unix(str(path))
                    except ControlSocketError as exc:
                        return "refusing to replace it" in str(exc)
                    return False
                assert _as_other_user(65534, second) == 0
            else:
                path.chmod(0)
                with pytest.raises(ControlSocketError, match="refusing to replace it"):
                    bind_unix(str(path))
                path.chmod(0o600)
            assert path.exists() and request(str(path), {"cmd": "status"})["who"] == "first"
    finally:
        first.stop()
        os.rmdir(shared)


def test_a_stale_socket_is_still_replaced(tmp_path):
    """The other side of row 11: a socket file nobody listens on (connection refused) is replaced."""
    path = tmp_path / "ctl.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()
    bind_unix(str(path)).close()


# --- scenario requests that cost more than the daemon can give: rows 6, 7, 8 -----------------

ALIAS_BOMB = "".join(f"{k}: &{k} [{', '.join([f'*{p}'] * 9 if p else ['lol'] * 9)}]\n"
                     for p, k in zip([None, *"abcdefgh"], "abcdefghi"))
ALIAS_BOMB = "name: bomb\nduration_s: 1\ninitial_position_mm: 37.5\n" + ALIAS_BOMB


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def setpoints_scenario(path: Path, n: int) -> Path:
    """A valid scenario of `n` set-points (a big file the checks accept)."""
    times = ", ".join(f"{0.02 * i:.2f}" for i in range(n))
    positions = ", ".join(f"{37.5 + (i % 2):.1f}" for i in range(n))
    path.write_text(f"name: many\nduration_s: {0.02 * n + 1:.2f}\ninitial_position_mm: 37.5\n"
                    f"reference:\n  type: setpoints\n  times_s: [{times}]\n  positions_mm: [{positions}]\n"
                    "  transition_s: 0.01\nevaluation:\n  kind: tracking\n")
    return path


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("budget")
    sock = tmp / "ctl.sock"
    proc = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--config", str(daemon_config(tmp)),
                             "--socket", str(sock)], cwd=ROOT, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)
    try:
        wait_daemon_running(sock, proc, 30.0)
        yield sock, proc
    finally:
        proc.kill()
        proc.wait()


def test_an_alias_bomb_scenario_is_refused_at_once_without_memory(daemon, tmp_path):
    """Row 6: refused by the node bound (rtctl.core.schema.MAX_YAML_NODES) in the reader's
    child; the daemon's memory does not move and status answers right after."""
    sock, proc = daemon
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(ALIAS_BOMB)
    before = rss_kb(proc.pid)
    with hostile("control socket: YAML alias bomb scenario"):
        t0 = time.monotonic()
        ctl = run_cli("ctl", "--socket", str(sock), "reference", "--scenario", str(bomb), timeout=60)
        took = time.monotonic() - t0
        assert ctl.returncode == 2 and "aliases are expanded" in ctl.stderr, ctl.stderr
        print(f"alias bomb ({len(ALIAS_BOMB)} bytes): refused in {took:.2f} s (with ctl's start), "
              f"daemon RSS {before} -> {rss_kb(proc.pid)} kB")
        assert rss_kb(proc.pid) - before < 20_000
        assert timed_status(sock, 5.0) < 1.0


def test_a_scenario_over_the_size_bound_is_refused_unread(daemon, tmp_path):
    """Row 7, the size: 1.4 MB passed the old 4 MiB bound; MAX_YAML_BYTES refuses it by fstat."""
    from rtctl.core.schema import MAX_YAML_BYTES

    big = setpoints_scenario(tmp_path / "big.yaml", 60_000)
    assert big.stat().st_size > MAX_YAML_BYTES
    with hostile("control socket: 1.4 MB scenario"):
        ctl = run_cli("ctl", "--socket", str(daemon[0]), "reference", "--scenario", str(big), timeout=60)
        assert ctl.returncode == 2 and "byte limit" in ctl.stderr, ctl.stderr


def test_an_accepted_scenario_is_read_off_the_loops_path(daemon, tmp_path):
    """Row 7, the cost: the largest kind of file the bounds accept takes ~1-2 s to parse. It is
    parsed in a child process below the loop's priority, so meanwhile `status` answers as
    fast as when quiet (bound: the quiet round trip's worst plus one throttle pause and the
    reply poll) and the loop misses no more deadlines than the quiet window's share plus
    the host's jitter (twice the quiet share plus one slot in a hundred, as the hostile
    socket suite judges)."""
    from rtctl.core.schema import MAX_YAML_BYTES
    from rtctl.daemon.control_socket import PENDING_POLL_S

    sock, _ = daemon
    n = 16_000   # ~13 bytes a set-point: 200-250 kB
    big = setpoints_scenario(tmp_path / "big.yaml", n)
    assert 0.5 * MAX_YAML_BYTES < big.stat().st_size <= MAX_YAML_BYTES
    quiet = [timed_status(sock, 5.0) for _ in range(5)]
    bound_s = max(quiet) + MAX_THROTTLE_S + PENDING_POLL_S
    a = request(str(sock), {"cmd": "status"})
    result: list = []
    th = threading.Thread(target=lambda: result.append(
        request(str(sock), {"cmd": "reference", "scenario": str(big)}, timeout_s=150.0)))
    with hostile("control socket: a large accepted scenario"):
        th.start()
        lat = []
        while th.is_alive():
            lat.append(timed_status(sock, 5.0))
            time.sleep(0.05)
        th.join()
        b = request(str(sock), {"cmd": "status"})
        assert result[0]["ok"], result
        print(f"scenario of {big.stat().st_size} bytes: {len(lat)} status during its reading, max "
              f"{max(lat) * 1e3:.1f} ms (bound {bound_s * 1e3:.0f} ms)")
        assert len(lat) >= 3 and max(lat) <= bound_s, (lat, bound_s)
        slots = (b["cycles"] - a["cycles"]) + (b["overruns"] - a["overruns"])
        missed = (b["overruns"] - a["overruns"]) / max(slots, 1)
        assert b["fault"] is None and missed <= 0.01 + 2 * a["overruns"] / max(a["cycles"], 1), (missed, b)


def test_a_multisine_of_2000_tones_is_refused(daemon, tmp_path):
    """Row 8: the tones are bounded (rtctl.reference.scenario.MAX_MULTISINE_COMPONENTS)."""
    n = 2000
    path = tmp_path / "tones.yaml"
    path.write_text(yaml_multisine(n))
    with hostile("control socket: multisine of 2000 tones"):
        ctl = run_cli("ctl", "--socket", str(daemon[0]), "reference", "--scenario", str(path), timeout=60)
        assert ctl.returncode == 2 and "tones" in ctl.stderr, ctl.stderr
        assert request(str(daemon[0]), {"cmd": "status"})["fault"] is None
    check = run_cli("check-config", str(CONFIGS / "testbed.yaml"), "--scenario", str(path))
    assert check.returncode == 2 and "tones" in check.stderr


def yaml_multisine(n: int) -> str:
    freqs = ", ".join(f"{0.1 + 0.1 * i:.1f}" for i in range(n))
    amps = ", ".join(["0.001"] * n)
    return (f"name: tones\nduration_s: 2\ninitial_position_mm: 37.5\nreference:\n  type: multisine\n"
            f"  center_mm: 37.5\n  frequencies_hz: [{freqs}]\n  amplitudes_mm: [{amps}]\n"
            "evaluation:\n  kind: tracking\n")
