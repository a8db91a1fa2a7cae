"""The `telemetry:` section: the CSV log and the live UDP stream (rtctl/telemetry/writer.py)."""

from __future__ import annotations

from dataclasses import dataclass

from rtctl.config.parsed import Parsed
from rtctl.core.schema import Reader, short_repr

__all__ = ["PLOTJUGGLER_UDP_PORT", "TelemetryConfig", "parse_telemetry"]

PLOTJUGGLER_UDP_PORT = 9870  # PlotJuggler's UDP server default


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    """The `telemetry:` section."""

    log_path: str | None = None
    ring_records: int = 16384
    udp_enabled: bool = False
    udp_host: str = "127.0.0.1"
    udp_port: int = PLOTJUGGLER_UDP_PORT
    udp_rate_hz: float = 50.0
    rotate_mb: float = 100.0     # 0: one file (1 kHz writes ~370 MB/h)
    keep_files: int = 20         # 0: keep every part


def parse_telemetry(r: Reader, parsed: Parsed | None = None) -> TelemetryConfig:
    """Absent: the defaults. Reads nothing of the other sections."""
    log_path = r.raw("log_path", None)
    if log_path is not None and (not isinstance(log_path, str) or not log_path.strip()):
        raise r.error("log_path", f"must be a path or null, got {short_repr(log_path)}")
    ring = r.integer("ring_records", 16384, ge=64, le=10_000_000)
    u = r.section("udp")
    cfg = TelemetryConfig(log_path=log_path, ring_records=ring,
                          udp_enabled=u.boolean("enabled", False),
                          udp_host=u.string("host", "127.0.0.1"),
                          udp_port=u.integer("port", PLOTJUGGLER_UDP_PORT, ge=1, le=65535),
                          udp_rate_hz=u.number("rate_hz", 50.0, gt=0.0, le=10_000.0),
                          rotate_mb=r.number("rotate_mb", 100.0, ge=0.0, le=1e6),
                          keep_files=r.integer("keep_files", 20, ge=0, le=1_000_000))
    u.done()
    r.done()
    return cfg
