"""The `daemon:` section (`rtctl run`, rtctl/daemon/service.py) and the OS settings it asks for."""

from __future__ import annotations

from dataclasses import dataclass, field

from rtctl.config.parsed import Parsed, bounded
from rtctl.controllers import CONTROLLER_NAMES
from rtctl.core.schema import Reader
from rtctl.core.units import MM

__all__ = ["DEFAULT_SOCKET_PATH", "RtSettings", "DaemonConfig", "parse_daemon"]

DEFAULT_SOCKET_PATH = "/run/rtctl/rtctl.sock"


@dataclass(frozen=True, slots=True)
class RtSettings:
    """What to ask of the OS (rtctl.runtime.rt_os.apply); the defaults change nothing but the collector."""

    sched_fifo_priority: int = 0             # 1..99; 0 leaves the scheduler alone
    cpu_affinity: tuple[int, ...] = ()       # CPUs for the loop thread; () leaves it alone
    mlockall: bool = False                   # lock current and future pages in RAM
    cpu_dma_latency_us: int | None = None    # PM QoS limit on CPU wake-up (0: no deep idle states)
    gc_freeze: bool = True                   # gc.collect(); gc.freeze(); collector off during the run


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    """The `daemon:` section (SI)."""

    socket_path: str = DEFAULT_SOCKET_PATH
    controller: str = "pid"
    fallback_controller: str | None = "pid"
    loopback_initial_position_m: float | None = None   # None: mid-stroke
    setpoint_speed_m_s: float = 0.05
    spin_s: float = 200e-6
    gil_switch_interval_s: float = 100e-6
    rt: RtSettings = field(default_factory=RtSettings)
    watchdog_max_miss_fraction: float = 0.1
    request_timeout_s: float = 2.0
    reset_healthy_s: float = 0.1


def _fallback(r: Reader) -> str | None:
    fallback = r.raw("fallback_controller", "pid")
    if fallback in (None, "none"):
        return None
    if fallback not in CONTROLLER_NAMES:
        raise r.error("fallback_controller", f"must be one of {', '.join(CONTROLLER_NAMES)} or none; "
                                             f"got {fallback!r}")
    return fallback


def _rt_settings(r: Reader) -> RtSettings:
    prio = r.integer("sched_fifo_priority", 0, ge=0, le=99)
    cpus = r.raw("cpu_affinity", [])
    if not isinstance(cpus, list) or any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in cpus):
        raise r.error("cpu_affinity", f"must be a list of CPU numbers (empty: any CPU), got {cpus!r}")
    qos = r.raw("cpu_dma_latency_us", None)
    if qos is not None and (isinstance(qos, bool) or not isinstance(qos, int) or qos < 0):
        raise r.error("cpu_dma_latency_us", f"must be a whole number of microseconds >= 0 or null, got {qos!r}")
    return RtSettings(sched_fifo_priority=prio, cpu_affinity=tuple(cpus),
                      mlockall=r.boolean("mlockall", False), cpu_dma_latency_us=qos,
                      gc_freeze=r.boolean("gc_freeze", True))


def parse_daemon(r: Reader, parsed: Parsed) -> DaemonConfig:
    """Absent: the defaults. The start position lies within the model's stroke, the spin
    before each deadline within the loop period."""
    stroke_mm = parsed["model"].stroke_m / MM
    period_s = parsed["loop"].period_s
    socket_path = r.string("socket_path", DEFAULT_SOCKET_PATH)
    controller = r.string("controller", "pid", choices=CONTROLLER_NAMES)
    fallback = _fallback(r)
    x0 = None
    if r.has("loopback_initial_position_mm"):
        x0 = bounded(r, "loopback_initial_position_mm", r.number("loopback_initial_position_mm", ge=0.0),
                     parsed.model_key("stroke_mm"), le=stroke_mm) * MM
    speed = r.number("setpoint_speed_mm_s", 50.0, gt=0.0) * MM
    spin = r.number("spin_us", 200.0, ge=0.0) * 1e-6
    if spin >= period_s:
        raise r.error("spin_us", f"must be shorter than the loop period ({period_s * 1e6:g} us, loop.rate_hz)")
    gil = r.number("gil_switch_interval_us", 100.0, ge=10.0, le=5000.0) * 1e-6
    rt = _rt_settings(r)
    miss = r.number("watchdog_max_miss_fraction", 0.1, ge=0.0, le=1.0)
    timeout = r.number("request_timeout_s", 2.0, gt=0.0, le=60.0)
    # As long as the DSP's own watchdog window (docs/protocol.md): one clean window before re-arming.
    healthy = r.number("reset_healthy_ms", 100.0, ge=0.0, le=60_000.0) * 1e-3
    r.done()
    return DaemonConfig(socket_path=socket_path, controller=controller, fallback_controller=fallback,
                        loopback_initial_position_m=x0, setpoint_speed_m_s=speed, spin_s=spin,
                        gil_switch_interval_s=gil, rt=rt, watchdog_max_miss_fraction=miss,
                        request_timeout_s=timeout, reset_healthy_s=healthy)
