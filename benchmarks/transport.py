"""Command-to-feedback round trip over each transport, beside the raw transport round trip.

    python -m benchmarks.transport [--samples N]

Protocol round trip: `write()` of command seq s until the `read()` that returns the
first FEEDBACK echoing s (the virtual DSP sends feedback every 1 ms, so about half
a period of waiting is part of it; the send phase is randomised). Raw round trip:
the same bytes bounced by an echo at the other end of the same transport: pyserial
on a pty with an echo process (also the raw figure for slcan, which rides the same
pty), python-can virtual with an echo thread.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

from rtctl.core.units import MS

ROOT = Path(__file__).resolve().parent.parent

_ECHO = """
import os, select, sys
fd = int(sys.argv[1])
while True:
    select.select([fd], [], [])
    data = os.read(fd, 4096)
    if not data:
        break
    os.write(fd, data)
"""


def _stats(samples: list[float]) -> dict[str, float]:
    return {"median_s": statistics.median(samples),
            "p99_s": statistics.quantiles(samples, n=100)[98], "n": float(len(samples))}


def _protocol_rtt(driver, n: int, rng: random.Random) -> list[float]:
    """Round trips of n commands; the driver is open and the DSP answering."""
    out: list[float] = []
    clock = time.monotonic
    for _ in range(n):
        time.sleep(rng.uniform(0.0, 0.001))
        driver.read()
        t0 = clock()
        driver.write(0.0, False)
        seq = driver.cmd_seq
        deadline = t0 + 1.0
        while driver.echo_seq != seq:
            time.sleep(0)        # lets a DSP thread have the GIL (else it waits a 5 ms switch interval)
            driver.read()
            if clock() > deadline:
                raise TimeoutError("no feedback echoing the command within 1 s")
        out.append(clock() - t0)
    return out


class _Dsp:
    """The virtual DSP in a subprocess on a pty it makes."""

    def __init__(self, transport: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "rtctl.hil.dsp", "--transport", transport,
                                      "--port", "pty"], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        line = self.proc.stdout.readline()
        if "event=ready" not in line:
            self.proc.kill()
            raise RuntimeError(f"virtual DSP did not start: {line!r}")
        self.port = line.split(" port=")[1].split()[0]

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(5)


def bench_serial(n: int, rng: random.Random) -> list[float]:
    from rtctl.drivers.backends.serial_driver import SerialDriver

    dsp = _Dsp("serial")
    try:
        with SerialDriver(dsp.port) as d:
            return _protocol_rtt(d, n, rng)
    finally:
        dsp.close()


def bench_slcan(n: int, rng: random.Random) -> list[float]:
    from rtctl.drivers.backends.can_driver import CanDriver

    dsp = _Dsp("slcan")
    try:
        with CanDriver("slcan", dsp.port, bitrate=1_000_000, bus_sleep_after_open=0) as d:
            return _protocol_rtt(d, n, rng)
    finally:
        dsp.close()


def bench_can_virtual(n: int, rng: random.Random) -> list[float]:
    from rtctl.drivers.backends.can_driver import CanDriver
    from rtctl.hil.dsp import cli as vdsp

    link = vdsp.CanLink("virtual", "bench-protocol", None, 1)
    core = vdsp.make_core(link.send)
    stop = threading.Event()
    th = threading.Thread(target=vdsp.run, args=(core, link, stop), daemon=True)
    th.start()
    try:
        with CanDriver("virtual", "bench-protocol") as d:
            return _protocol_rtt(d, n, rng)
    finally:
        stop.set()
        th.join(5)
        link.close()


def raw_pty(n: int, rng: random.Random, size: int = 13) -> list[float]:
    """pyserial on a pty slave; an echo process on the master."""
    import serial

    master, slave = os.openpty()
    tty.setraw(slave)
    echo = subprocess.Popen([sys.executable, "-c", _ECHO, str(master)], pass_fds=(master,))
    ser = serial.serial_for_url(os.ttyname(slave), baudrate=921600, timeout=0)
    out: list[float] = []
    payload = bytes(range(1, size + 1))
    try:
        for _ in range(n):
            time.sleep(rng.uniform(0.0, 0.001))
            t0 = time.monotonic()
            os.write(ser.fd, payload)
            got = 0
            while got < size:
                time.sleep(0)
                got += len(ser.read(size - got))
                if time.monotonic() - t0 > 1.0:
                    raise TimeoutError("pty echo did not answer")
            out.append(time.monotonic() - t0)
    finally:
        ser.close()
        echo.kill()
        echo.wait()
        for fd in (master, slave):
            os.close(fd)
    return out


def raw_can_virtual(n: int, rng: random.Random) -> list[float]:
    """python-can virtual bus; an echo thread on a second bus of the same channel."""
    import can

    a = can.Bus(interface="virtual", channel="bench-raw")
    b = can.Bus(interface="virtual", channel="bench-raw")
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            m = b.recv(0.05)
            if m is not None:
                b.send(m)

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    msg = can.Message(arbitration_id=0x22, is_extended_id=False, data=bytes(8))
    out: list[float] = []
    try:
        for _ in range(n):
            time.sleep(rng.uniform(0.0, 0.001))
            t0 = time.monotonic()
            a.send(msg)
            while a.recv(0.0) is None:
                time.sleep(0)
                if time.monotonic() - t0 > 1.0:
                    raise TimeoutError("virtual echo did not answer")
            out.append(time.monotonic() - t0)
    finally:
        stop.set()
        th.join(5)
        a.shutdown()
        b.shutdown()
    return out


def bench_transports(samples: int = 500, seed: int = 1) -> dict[str, dict[str, dict[str, float]]]:
    """{transport: {"protocol": stats, "raw": stats}}, stats = median_s, p99_s, n."""
    rng = random.Random(seed)
    runs: dict[str, tuple[Callable, Callable]] = {
        "serial_pty": (bench_serial, raw_pty),
        "slcan_pty": (bench_slcan, lambda n, r: raw_pty(n, r, size=22)),   # one slcan feedback line
        "can_virtual": (bench_can_virtual, raw_can_virtual),
    }
    return {name: {"protocol": _stats(proto(samples, rng)), "raw": _stats(raw(samples, rng))}
            for name, (proto, raw) in runs.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.transport", description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=500)
    args = ap.parse_args(argv)
    res = bench_transports(args.samples)
    print(f"{'transport':<12} {'protocol median':>16} {'p99':>9} {'raw median':>11} {'p99':>9}  (ms)")
    for name, r in res.items():
        p, w = r["protocol"], r["raw"]
        print(f"{name:<12} {p['median_s'] / MS:16.3f} {p['p99_s'] / MS:9.3f} "
              f"{w['median_s'] / MS:11.3f} {w['p99_s'] / MS:9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
