"""The C reference of the device side (firmware/), built with the system C compiler and run
as a virtual DSP on a pseudo-terminal, as the tests about the firmware use it."""

from __future__ import annotations

import queue
import shutil
import signal
import subprocess
import threading
from pathlib import Path

from support.dsp import parse

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
# rtdsp.c's RT_BREAK: the rule each broken build breaks (docs/conformance.md)
BREAKS = {"framing": 1, "crc": 2, "sequence": 3, "watchdog": 4, "latch": 5, "fault-bits": 6,
          "heartbeat": 7, "safe-action": 8}
CFLAGS = ("-std=c11", "-O2", "-Wall", "-Wextra", "-Werror")


def compiler() -> str | None:
    return shutil.which("cc")


def build(out_dir: Path, breaks: str | None = None, *, shared: bool = False) -> Path:
    """Compile the firmware (warnings are errors); the executable, or with `shared` the
    library of the core alone (for ctypes)."""
    cc = compiler()
    assert cc, "no C compiler (cc) on this machine"
    n = BREAKS[breaks] if breaks else 0
    if shared:
        out = out_dir / "librtdsp.so"
        cmd = [cc, *CFLAGS, "-shared", "-fPIC", "-o", str(out), str(FIRMWARE / "rtdsp.c"), "-lm"]
    else:
        out = out_dir / f"rtdsp-sim-{breaks or 'ok'}"
        cmd = [cc, *CFLAGS, f"-DRT_BREAK={n}", "-o", str(out), str(FIRMWARE / "rtdsp.c"),
               str(FIRMWARE / "sim_main.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


def sim_args(config) -> list[str]:
    """The simulated board's parameters from an rtctl config: the DSP's defaults (watchdog
    100 ms, heartbeat 10 Hz, 1 kHz loop) and the config's rig, hold law and null."""
    from rtctl.controllers.model import third_order_model

    sa, plant = config.limits.safe_action, config.plant
    values = {
        "--resolution-m": config.encoder.resolution_m, "--watchdog-s": 0.1,
        "--feedback-hz": min(config.loop.rate_hz, 1000.0), "--heartbeat-hz": 10.0,
        "--safe-current-a": config.limits.safe_current_a, "--rated-a": plant.rated_current_a,
        "--loop-hz": 1000.0, "--stroke-m": plant.stroke_m, "--node": 1, "--action": sa.action,
        "--kp": sa.gain_a_per_m, "--ki": sa.integral_a_per_m_s, "--limit-a": sa.limit_a,
        "--center-rate": sa.center_rate_m_s,
        "--kv-m-s-per-a": third_order_model(plant).velocity_gain_m_s_per_a,
        "--spool-s": plant.spool_time_constant_s, "--bias-a": plant.valve_null_bias_a,
        "--x0-m": plant.stroke_m / 2,
    }
    return [a for k, v in values.items() for a in (k, repr(v))]


class FirmwareProcess:
    """The built firmware in a subprocess (SCHED_FIFO 49, as tests run the Python virtual
    DSP: below the host's 50); its ready line's port, its event lines in a queue."""

    def __init__(self, exe: Path, *args: str) -> None:
        self.proc = subprocess.Popen([str(exe), *args, "--sched-fifo", "49"], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        ready = self.proc.stdout.readline()
        if "event=ready" not in ready:
            self.proc.kill()
            raise RuntimeError(f"firmware did not start: {ready!r} {self.proc.stderr.read()!r}")
        self.ready = parse(ready)
        self.port = self.ready["port"]
        self.lines: queue.Queue[str] = queue.Queue()
        self._pump = threading.Thread(target=lambda: [self.lines.put(ln) for ln in self.proc.stdout], daemon=True)
        self._pump.start()

    def stop(self) -> str:
        """SIGTERM; the exit line."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(5)
        self._pump.join(5)
        lines = []
        while not self.lines.empty():
            lines.append(self.lines.get_nowait())
        return next((ln for ln in reversed(lines) if "event=exit" in ln), "")

    def __enter__(self) -> "FirmwareProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
