"""A human view of a running daemon: `rtctl ctl status` as a table, and `rtctl ctl watch`.

The status reply (rtctl/daemon/status.py) is JSON for machines; these render it for a
person at a terminal: what runs, where the piston is, what it is told, what went wrong.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, TextIO

# A person reads a changing figure a few times a second; a status reply costs the daemon's
# control thread ~0.1-0.3 ms of its 5 % duty cycle (control_socket.DUTY_CYCLE), so 5 Hz uses
# ~0.1 % of a core.
WATCH_INTERVAL_S = 0.2


def _num(x: Any, fmt: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, fmt)


def _faults_line(st: Mapping[str, Any]) -> str:
    device = ", ".join(st.get("device_faults") or []) or "none"
    return f"{st.get('fault') or 'none'}   device: {device}"


def _latency_line(st: Mapping[str, Any]) -> str:
    lat = st.get("latency_us") or {}
    comp = st.get("compute_us") or {}
    return (f"wake-up p50 {_num(lat.get('p50'), '.0f')} / p99 {_num(lat.get('p99'), '.0f')} / max "
            f"{_num(lat.get('max'), '.0f')} us; compute p99 {_num(comp.get('p99'), '.0f')} us")


def status_rows(st: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(label, value) rows of a status reply, in the order an operator looks."""
    drv = st.get("driver") or {}
    tel = st.get("telemetry") or {}
    fb = st.get("fallback")
    rw = st.get("runaway")
    rows = [
        ("state", f"{st.get('state')}   controller {st.get('controller')}"
                  f"   (available: {', '.join(st.get('controllers') or [])})"),
        ("loop", f"{_num(st.get('rate_hz'), 'g')} Hz, t = {_num(st.get('t_s'), '.1f')} s, "
                 f"{st.get('cycles')} cycles, {st.get('overruns')} overruns"),
        ("position", f"{_num(st.get('position_mm'), '.3f')} mm   reference {_num(st.get('reference_mm'), '.3f')}"
                     f" mm ({st.get('reference')})"),
        ("current", f"{_num(st.get('current_ma'), '.3f')} mA"),
        ("fault", _faults_line(st)),
        ("fallback", "none" if fb is None else f"{fb['controller']} since cycle {fb['cycle']}: {fb['cause']}"),
        ("runaway", "none" if rw is None else f"{rw.get('controller')} at cycle {rw.get('cycle')}: "
                                              f"{rw.get('cause')}"),
        ("timing", _latency_line(st)),
        ("driver", f"{drv.get('name')} {'open' if drv.get('open') else 'closed'}, frames rx "
                   f"{drv.get('frames_rx')} tx {drv.get('frames_tx')}, crc errors {drv.get('crc_errors')}, "
                   f"decode errors {drv.get('decode_errors')}, last error: {drv.get('last_error') or 'none'}"),
        ("telemetry", f"log {tel.get('log') or 'none'}, {tel.get('rows_written')} rows, "
                      f"{tel.get('dropped_records')} dropped" + (f", error: {tel['error']}" if tel.get("error") else "")),
    ]
    for f in (st.get("faults") or [])[-5:]:
        rows.append(("history", f"cycle {f.get('cycle')} (t = {_num(f.get('t_s'), '.3f')} s): {f.get('cause')}"))
    return rows


def status_table(st: Mapping[str, Any]) -> str:
    """The status reply as an aligned two-column table."""
    rows = status_rows(st)
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def watch_line(st: Mapping[str, Any]) -> str:
    """One line of a status reply: the live values, the fault, the active controller."""
    return (f"t={_num(st.get('t_s'), '.2f')}s {st.get('state')} {st.get('controller')} "
            f"x={_num(st.get('position_mm'), '.3f')}mm r={_num(st.get('reference_mm'), '.3f')}mm "
            f"i={_num(st.get('current_ma'), '.3f')}mA overruns={st.get('overruns')} "
            f"fault={st.get('fault_code') or 'none'} device={','.join(st.get('device_faults') or []) or 'none'}")


def watch(fetch: Callable[[], Mapping[str, Any]], interval_s: float, count: int | None,
          out: TextIO = sys.stdout) -> None:
    """Fetch the status every `interval_s` (absolute deadlines) and show it: on a terminal the
    table redrawn in place, else one line per sample; `count` samples, or until interrupted.
    Raises what `fetch` raises (the daemon gone)."""
    tty = out.isatty()
    n = 0
    deadline = time.monotonic()
    while count is None or n < count:
        st = fetch()
        if tty:
            out.write("\x1b[H\x1b[2J" + status_table(st) + "\n")
        else:
            out.write(watch_line(st) + "\n")
        out.flush()
        n += 1
        deadline += interval_s
        time.sleep(max(0.0, deadline - time.monotonic()))
