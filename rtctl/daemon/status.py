"""`rtctl ctl status`: what the daemon reports of its loop, supervisor, driver and telemetry."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from rtctl.controllers import CONTROLLER_NAMES
from rtctl.drivers.wire.protocol import device_fault_names
from rtctl.runtime.supervisor import STATE_NAMES
from rtctl.core.units import MA, MM

if TYPE_CHECKING:
    from rtctl.daemon.parts import DaemonParts


def daemon_status(daemon: DaemonParts) -> dict[str, Any]:
    """The status reply: JSON-able, engineering units at this edge."""
    loop, sup, w = daemon.loop, daemon.supervisor, daemon.writer
    res = loop.result
    ds = daemon.driver.status()
    bits = daemon.driver.feedback.device_faults
    return {
        "controller": loop.controller.name,
        "state": STATE_NAMES[sup.state],
        "cycles": res.cycles,
        "overruns": res.overruns,
        "t_s": loop.t_s,
        "rate_hz": daemon.config.loop.rate_hz,
        "latency_us": loop.latency.summary_us(),
        "compute_us": loop.compute.summary_us(),
        "position_mm": loop.y_m / MM,
        "reference_mm": loop.ref.x_m / MM,
        "current_ma": loop.u_out_a / MA,   # commanded in the last cycle (safe in a fault)
        "reference": getattr(loop.reference, "label", type(loop.reference).__name__),
        "fault": str(sup.latched) if sup.latched is not None else None,
        "fault_code": sup.latched.code if sup.latched is not None else None,
        "faults": [{"t_s": f.t_s, "cycle": f.cycle, "code": f.code, "cause": str(f)} for f in list(sup.faults)],
        "device_faults": device_fault_names(bits),
        "switches": sup.switches,
        "fallbacks": sup.fallbacks,
        "fallback": _fallback_status(sup.fallback_info),
        "runaway": sup.first_runaway,
        "controllers": sorted(daemon.available, key=CONTROLLER_NAMES.index),
        "driver": {"name": ds.name, "open": ds.open, "frames_rx": ds.frames_rx, "frames_tx": ds.frames_tx,
                   "crc_errors": ds.crc_errors, "decode_errors": ds.decode_errors,
                   "last_error": ds.last_error},
        "telemetry": {"log": daemon.log_path, "dropped_records": daemon.ring.dropped,
                      "rows_written": w.rows_written, "rows_lost": w.rows_lost, "udp_sent": w.udp_sent,
                      "udp_errors": w.udp_errors, "error": w.error},
    }


def _fallback_status(info: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """`fallback` in the status: the controller in charge, why, since which cycle (None: none)."""
    if info is None:
        return None
    return {"controller": info["controller"], "cause": info["cause"], "cycle": info["cycle"]}
