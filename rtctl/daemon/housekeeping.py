"""The daemon's housekeeping thread ("rtctl-house"): the supervisor's events to the log and to
systemd, the watchdog pings, the lost-link stop and the dropped-records warnings.

It works in the loop's sleep (SlackGate) and looks every 0.25 s (a quarter of the systemd
watchdog interval when that is shorter). The control socket is served from cycle
START_CYCLES on, so requests queued while the daemon started wait for the first cycles.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

from rtctl.core.fault import LINK
from rtctl.runtime.sdnotify import status_for_event

if TYPE_CHECKING:
    from rtctl.daemon.parts import DaemonParts

log = logging.getLogger("rtctl.daemon.service")   # the daemon's log: one logger for its threads

START_CYCLES = 20   # the control socket is served from this cycle on


def loop_healthy(d_cycles: int, d_overruns: int, max_miss_fraction: float) -> bool:
    """Healthy when the loop cycled since the last look and missed at most `max_miss_fraction`
    of the deadlines in between (the watchdog is pinged only then)."""
    if d_cycles <= 0:
        return False
    return d_overruns <= max_miss_fraction * (d_cycles + d_overruns)


class Housekeeping:
    """The housekeeping of one daemon; `start` runs `run` in its own thread, `stop` ends it."""

    def __init__(self, daemon: DaemonParts) -> None:
        self.daemon = daemon
        self.stop_event = threading.Event()
        self.ready_sent = False    # READY=1 went out (before it, READY's STATUS says it all)
        self._thread: threading.Thread | None = None
        self._last_cycles = self._last_overruns = self._last_dropped = 0
        self._unhealthy_logged = False
        self._shown_fault: str | None = None
        self._link_failing = False

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="rtctl-house", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self.stop_event.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def drain_events(self) -> None:
        """Log the supervisor's events; each state change also goes to systemd's STATUS=."""
        d = self.daemon
        events = d.supervisor.events
        while not events.empty():
            ev = events.get_nowait()
            level = logging.WARNING if ev.kind in ("fault", "fallback") else logging.INFO
            log.log(level, "%s at t=%.3f s (cycle %d): %s", ev.kind, ev.t_s, ev.cycle, ev.message)
            status = status_for_event(ev.kind, ev.message, d.loop.controller.name)
            if status is not None and self.ready_sent:   # before READY=1, READY's STATUS says it
                d.notifier.status(status)   # `systemctl status rtctl` shows every state change

    def run(self) -> None:
        """The thread: serve the socket once the loop has started, then look every interval."""
        d = self.daemon
        interval = 0.25
        if d.notifier.watchdog_enabled:
            interval = min(interval, d.notifier.watchdog_interval_s / 4.0)
        # Start-up work off the first cycles: requests queued while the daemon started (in the
        # socket's backlog) are served only once the loop has run START_CYCLES cycles.
        while d.server is not None and d.loop.result.cycles < START_CYCLES and not self.stop_event.wait(0.005):
            pass
        if d.server is not None and not self.stop_event.is_set():
            d.server.start()
        while not self.stop_event.wait(interval):
            d.gate.wait(300e-6)
            self.drain_events()
            self._show_fault()
            self._stop_on_lost_link()
            self._watchdog(interval)
            if d.ring.dropped != self._last_dropped:
                log.warning("telemetry: %d records dropped so far (ring full)", d.ring.dropped)
                self._last_dropped = d.ring.dropped

    def _running_text(self) -> str:
        d = self.daemon
        return f"running {d.loop.controller.name} at {d.config.loop.rate_hz:g} Hz"

    def _status_text(self) -> str:
        fault = self.daemon.supervisor.latched
        return f"faulted: {fault}" if fault is not None else self._running_text()

    def _show_fault(self) -> None:
        fault = self.daemon.supervisor.latched
        if fault is not self._shown_fault:
            self._shown_fault = fault
            if self.ready_sent:   # before READY=1, READY's STATUS says it
                self.daemon.notifier.status(self._status_text())

    def _stop_on_lost_link(self) -> None:
        """The driver failing in every cycle since the last look (whatever fault was latched
        first): the link is gone, and only a restart reopens it."""
        d = self.daemon
        sup = d.supervisor
        failing = sup.healthy_cycles == 0 and sup.last_cause is not None and sup.last_cause.code == LINK
        if failing and self._link_failing and not sup.stop_requested:
            log.error("link lost (%s): stopping", sup.last_cause)
            d.link_lost = True
            d.notifier.status(f"faulted: {sup.last_cause}")
            sup.request_stop()
        self._link_failing = failing

    def _watchdog(self, interval_s: float) -> None:
        """READY=1 after the first cycle; a watchdog ping only while the loop keeps its deadlines."""
        d = self.daemon
        res = d.loop.result
        cycles, overruns = res.cycles, res.overruns
        if not self.ready_sent and cycles > 0:
            d.notifier.ready(self._status_text())   # "faulted: ..." when a fault latched first
            self.ready_sent = True
            log.info("running: %s at %g Hz on %s", d.loop.controller.name, d.config.loop.rate_hz,
                     d.driver_name)
        healthy = loop_healthy(cycles - self._last_cycles, overruns - self._last_overruns,
                               d.cfg.watchdog_max_miss_fraction)
        if self.ready_sent and healthy and d.loop.running:
            d.notifier.watchdog()
            self._unhealthy_logged = False
        elif self.ready_sent and d.loop.running and not self._unhealthy_logged:
            log.warning("loop unhealthy (%d cycles, %d missed deadlines in %.2f s): no watchdog ping",
                        cycles - self._last_cycles, overruns - self._last_overruns, interval_s)
            self._unhealthy_logged = True
        self._last_cycles, self._last_overruns = cycles, overruns
