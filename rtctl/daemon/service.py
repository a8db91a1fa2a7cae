"""The controller daemon behind `rtctl run`: the control loop in real time, and its helpers.

Threads: the main thread runs the loop (SCHED_FIFO etc. when configured) and takes the
signals; "rtctl-control" serves the control socket; "rtctl-telemetry" writes the log
and the UDP stream; "rtctl-house" logs the supervisor's events, sends the systemd
notifications and warns about dropped records. The helpers time their work into the
loop's sleep (SlackGate) and the interpreter's switch interval is shortened
(`gil_switch_interval_us`), so the spin margin absorbs any wait for the interpreter lock.

The feedback checks, output limits and overrun check are the config's `safety:` section
(rtctl.runtime.safety.SafetyMonitor in the loop's hooks). The loopback plant in the daemon starts at `daemon.loopback_initial_position_mm`
(default: mid-stroke; `rtctl run --initial-position-mm`) with no disturbance. The
daemon arms at start and holds the measured position until a reference request;
`rtctl ctl reference --scenario NAME` plays a scenario's reference (after a min-snap
lead-in from the current reference) and, on the loopback plant only, switches that
scenario's disturbance on from the moment its reference starts.
SIGTERM, SIGINT, SIGHUP, SIGQUIT, SIGUSR1, SIGUSR2 (STOP_SIGNALS): the next cycle sends the
safe current, the log is flushed, the socket removed, exit 0.
A run that ends with a fault latched exits 4; a lost link (the driver's read failing in
every cycle for a housekeeping interval) ends the run with exit 3, for the service manager
to restart it. A reset
is refused until the feedback has passed every check for `daemon.reset_healthy_ms`.
"""

from __future__ import annotations

import logging
import math
import signal
from typing import Any

from rtctl.core.jit import jit_status
from rtctl.core.schema import ConfigError
from rtctl.daemon.control_socket import ControlServer, ControlSocketError
from rtctl.daemon.housekeeping import Housekeeping
from rtctl.daemon.parts import DaemonParts, RunOptions
from rtctl.daemon.requests import ControlRequests
from rtctl.daemon.status import daemon_status
from rtctl.runtime import rt_os
from rtctl.runtime.sdnotify import status_for_event
from rtctl.config import Config

log = logging.getLogger("rtctl.daemon.service")

# Each ends the daemon as SIGTERM does: the next cycle sends the safe current, the log is
# written whole, the socket removed, exit 0 (a fault latched before it: 4). SIGHUP (the
# terminal went away), SIGQUIT and SIGUSR1/2 would otherwise kill the process at once with
# the valve at its last current until the DSP's watchdog. SIGPIPE stays ignored, as Python
# sets it: a closed pipe is an EPIPE error where it happens (a telemetry send, a socket reply).
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT,
                                            signal.SIGUSR1, signal.SIGUSR2)



class Daemon(DaemonParts):
    """The daemon: its parts, the control socket and the helper threads; `run()` runs until stopped."""

    def __init__(self, config: Config, options: RunOptions = RunOptions()) -> None:
        super().__init__(config, options)
        self.requests = ControlRequests(self)
        self.server = ControlServer(self.socket_path, self.requests.handle, gate=self.gate) if options.serve else None
        self.house = Housekeeping(self)

    def status(self) -> dict[str, Any]:
        """The status reply (`rtctl ctl status`)."""
        return daemon_status(self)

    # --- run ----------------------------------------------------------------------------------

    def _on_signal(self, signum: int, frame: object) -> None:
        self.signal = signum
        self.supervisor.request_stop()

    def run(self) -> int:
        """Run until stopped (signal, `rtctl ctl stop`, or the duration); 0 when it ended cleanly."""
        previous = {s: signal.signal(s, self._on_signal) for s in STOP_SIGNALS}
        try:
            self._open()
            self._run_loop()
            self.house.drain_events()      # the last STATUS= lines (a fault, ...) before STOPPING=1
            self.notifier.status(status_for_event("stop", "", self.loop.controller.name) or "stopping")
            self.notifier.stopping()  # the valve is at the safe current now
        finally:
            self.driver.close()
            if self.server is not None:
                self.server.stop()
            self.requests.reader.close()
            self.writer.stop()
            self.house.stop()
            self.house.drain_events()
            self.notifier.close()
            for s, h in previous.items():
                signal.signal(s, h)
        return self._exit_code()

    def _open(self) -> None:
        """Socket, log, driver, then the helper threads; ConfigError (one line) when one cannot."""
        # The control socket is the instance lock: taken before any output file is touched,
        # so a second daemon on the same socket is refused before it truncates the log.
        if self.server is not None:
            try:
                self.server.bind()   # served once the loop has run its first cycles
            except ControlSocketError as exc:
                raise ConfigError(str(exc)) from None
        try:
            self.writer.open()   # ConfigError (one line) for a log that cannot be written or is locked
        except OSError as exc:
            raise ConfigError(f"cannot write the log {self.log_path}: {exc.strerror or exc}") from None
        self.driver.open()
        with rt_os.helper_threads(self.cfg.rt):   # SCHED_FIFO below the loop, when it has it
            self.writer.start()
            self.house.start()

    def _run_loop(self) -> None:
        """The loop in this thread, with the real-time settings applied for its run only
        (rt_os.loop_thread; after the helpers started: scheduling and affinity apply to this,
        the loop's, thread)."""
        try:
            with rt_os.loop_thread(self.cfg.rt, self.cfg.gil_switch_interval_s) as rt_state:
                self.rt_state = rt_state
                duration = self.options.duration_s if self.options.duration_s is not None else math.inf
                for name, why in self.unavailable.items():
                    log.info("controller %s not available: %s", name, why)
                log.info("starting: driver %s, controller %s, %g Hz, socket %s, log %s, %s",
                         self.driver_name, self.loop.controller.name, self.config.loop.rate_hz,
                         self.socket_path if self.server is not None else "-", self.log_path or "-",
                         jit_status())
                self.loop.run(duration)
        finally:
            self.house.stop()

    def _exit_code(self) -> int:
        """Log how the run ended; EXIT_LINK for a lost link, EXIT_FAULT with a fault latched, else 0."""
        res = self.loop.result
        lat = self.loop.latency.summary_us()
        why = f"signal {signal.Signals(self.signal).name}" if self.signal is not None else (
            "stop request" if self.supervisor.stop_requested else "end of duration")
        w = self.writer
        # dropped_records: every cycle not in the log (the ring full, or the log failed)
        log.info("stopped (%s): cycles=%d overruns=%d latency_p99_us=%.1f latency_max_us=%.1f "
                 "log_rows=%d dropped_records=%d fault=%s", why, res.cycles, res.overruns, lat["p99"],
                 lat["max"], w.rows_written, self.ring.dropped + w.rows_lost, self.supervisor.latched)
        if self.ring.dropped:
            log.warning("telemetry: %d records were dropped (ring full): the log has gaps", self.ring.dropped)
        from rtctl.core.exit_codes import EXIT_FAULT, EXIT_LINK, EXIT_LOG

        if self.link_lost:
            return EXIT_LINK
        if self.supervisor.latched is not None:
            return EXIT_FAULT
        if w.error is not None and self.log_path is not None:
            log.error("telemetry: the log is not whole: %d records not written (%s)", w.rows_lost, w.error)
            return EXIT_LOG
        return 0


def run_daemon(config: Config, options: RunOptions) -> int:
    """`rtctl run`: build the daemon and run it."""
    return Daemon(config, options).run()
