"""The virtual DSP as a separate process, as a test of the wire starts it (`python -m rtctl.hil.dsp`),
and the host-side helpers that drive a driver against it."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WATCHDOG_S = 0.1


class DspProcess:
    """`python -m rtctl.hil.dsp ... --port pty` in a subprocess; its event lines in a queue."""

    COMMAND: tuple[str, ...] = ("-m", "rtctl.hil.dsp.cli")   # `rtctl dsp`: ("-m", "rtctl", "dsp")

    def __init__(self, *args: str) -> None:
        # SCHED_FIFO, as the real DSP's firmware runs unpreempted: on a shared machine a plain
        # process is preempted for milliseconds, which a test of the wire must not take for a
        # fault of the link. 49: below the host loop's 50 (tests' daemon configs), which here
        # shares the DSP's two CPUs and must not be preempted by the device it serves.
        if "--sched-fifo" not in args:
            args = (*args, "--sched-fifo", "49")
        self.proc = subprocess.Popen([sys.executable, *self.COMMAND, *args], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        ready = self.proc.stdout.readline()
        if "event=ready" not in ready:
            self.proc.kill()
            raise RuntimeError(f"virtual DSP did not start: {ready!r} {self.proc.stderr.read()!r}")
        self.ready = parse(ready)
        self.port = self.ready["port"]
        self._pump_thread = threading.Thread(target=self._pump, daemon=True)
        self._pump_thread.start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_event(self, timeout_s: float = 5.0, **match: str) -> dict[str, str]:
        """The next event line whose fields include `match`."""
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no DSP event {match} within {timeout_s} s")
            try:
                ev = parse(self.lines.get(timeout=left))
            except queue.Empty:
                continue
            if all(ev.get(k) == v for k, v in match.items()):
                return ev

    def all_events(self, timeout_s: float = 30.0) -> list[dict[str, str]]:
        """Stop the DSP and return every event line it printed, to its `exit` line: all of
        them, however late a loaded host delivers them (the timeout bounds a hang only)."""
        self.stop()
        self._pump_thread.join(timeout_s)
        out = []
        while not self.lines.empty():
            out.append(parse(self.lines.get_nowait()))
        return out

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self) -> "DspProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def spin(d, n: int, current_a: float, enable: bool = True) -> None:
    """n host cycles of about 1 ms: read, command."""
    for _ in range(n):
        d.read()
        d.write(current_a, enable)
        time.sleep(0.001)


def spin_until(d, pred, current_a: float, enable: bool = True, timeout_s: float = 5.0) -> bool:
    """Keep commanding until pred() holds (no fixed count: a loaded machine runs slower)."""
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            return False
        spin(d, 1, current_a, enable)
    return True


def parse(line: str) -> dict[str, str]:
    return dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)


# --- DspCore on a fake clock --------------------------------------------------------------
