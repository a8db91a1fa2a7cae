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
import sys
import time
from dataclasses import dataclass, replace
from typing import Any

from rtctl.drivers.base import Driver
from rtctl.core.params import DisturbanceParams
from rtctl.runtime import rt_os
from rtctl.runtime.clock import MonotonicClock
from rtctl.config import Config, DaemonConfig, TelemetryConfig
from rtctl.daemon.control_socket import ControlServer, ControlSocketError, socket_is_live
from rtctl.controllers import CONTROLLER_NAMES, make_controller, term_names_of
from rtctl.controllers.base import Controller
from rtctl.telemetry.logfile import check_output_path, expand_time, log_metadata
from rtctl.runtime.loop import ControlLoop
from rtctl.runtime.slack_gate import SlackGate
from rtctl.runtime.runaway import RunawayMonitor
from rtctl.runtime.safety import SafetyMonitor
from rtctl.core.schema import ConfigError
from rtctl.daemon.requests import ControlRequests
from rtctl.daemon.status import daemon_status
from rtctl.daemon.housekeeping import Housekeeping
from rtctl.runtime.sdnotify import Notifier, status_for_event
from rtctl.reference.program import ReferenceProgram
from rtctl.runtime.supervisor import Supervisor, controller_id
from rtctl.telemetry.writer import TelemetryRing, TelemetryWriter
from rtctl.core.units import MM

log = logging.getLogger("rtctl.daemon.service")

# Each ends the daemon as SIGTERM does: the next cycle sends the safe current, the log is
# written whole, the socket removed, exit 0 (a fault latched before it: 4). SIGHUP (the
# terminal went away), SIGQUIT and SIGUSR1/2 would otherwise kill the process at once with
# the valve at its last current until the DSP's watchdog. SIGPIPE stays ignored, as Python
# sets it: a closed pipe is an EPIPE error where it happens (a telemetry send, a socket reply).
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT,
                                            signal.SIGUSR1, signal.SIGUSR2)



@dataclass(frozen=True, slots=True)
class RunOptions:
    """What `rtctl run` may override; None keeps the config's value."""

    driver: str | None = None
    port: str | None = None
    controller: str | None = None
    log_path: str | None = None
    duration_s: float | None = None
    socket_path: str | None = None
    initial_position_m: float | None = None
    serve: bool = True          # False: no control socket (benchmarks)
    rt: rt_os.RtSettings | None = None   # replaces the config's real-time settings
    spin_s: float | None = None
    overwrite: bool = False     # replace an existing log (else refused: exit 2)


class Daemon:
    """Builds the loop and its helpers from a config; `run()` runs until stopped. Its control
    requests are served by `requests` (rtctl.daemon.requests.ControlRequests)."""

    def __init__(self, config: Config, options: RunOptions = RunOptions()) -> None:
        self.config = config
        self.options = options
        cfg: DaemonConfig = config.daemon
        if options.rt is not None:
            cfg = replace(cfg, rt=options.rt)
        if options.spin_s is not None:
            cfg = replace(cfg, spin_s=options.spin_s)
        self.cfg = cfg
        self.telemetry_cfg: TelemetryConfig = config.telemetry
        self.period_s = config.loop.period_s
        self.stroke_m = config.model.stroke_m
        self.socket_path = options.socket_path or self.cfg.socket_path
        self.driver_name = options.driver or config.driver.name
        self.driver = self._make_driver()
        name = options.controller or self.cfg.controller
        first, fallback = self._build_controllers(name)
        self.supervisor = Supervisor(fallback=fallback, stop_on_fault=False,
                                     reset_healthy_cycles=math.ceil(self.cfg.reset_healthy_s / self.period_s))
        # every controller's term columns, available or not: one column set for every log
        self.ring = TelemetryRing(self.telemetry_cfg.ring_records,
                                  {controller_id(n): term_names_of(n) for n in CONTROLLER_NAMES})
        self.clock = MonotonicClock(self.cfg.spin_s)
        hold = ReferenceProgram(None, self.cfg.setpoint_speed_m_s)
        self.supervisor.request_reference(hold)  # committed at cycle 0: hold where the piston is
        truth = self.driver.truth if self.driver.capabilities.truth else None
        self.safety = SafetyMonitor(config, self.period_s, self.driver, clock=self.clock)  # the config's `safety:`
        self.supervisor.runaway = RunawayMonitor(self.safety.cfg, self.period_s, self.safety.bounds)
        self.loop = ControlLoop(self.driver, first[name], hold, self.clock, period_s=self.period_s,
                                limits=config.limits, truth=truth, supervisor=self.supervisor,
                                checks=(self.safety,), output_limits=self.safety.limits,
                                timing_check=self.safety.timing, sink=self.ring)
        self.gate = SlackGate(self.loop)
        self.writer, self.log_path = self._build_writer(name)
        self.requests = ControlRequests(self)
        self.server = ControlServer(self.socket_path, self.requests.handle, gate=self.gate) if options.serve else None
        self.notifier = Notifier()
        self.house = Housekeeping(self)
        self.signal: int | None = None
        self.link_lost = False
        self.rt_state: rt_os.RtState | None = None

    # --- construction ---------------------------------------------------------------------

    def _build_controllers(self, name: str) -> tuple[dict[str, Controller], Controller | None]:
        """Build every controller once (learns which are available and their term names): the
        first instance of each, and the fallback. ConfigError when `name` or the fallback is not."""
        self.available: dict[str, tuple[str, ...]] = {}
        self.unavailable: dict[str, str] = {}
        first: dict[str, Controller] = {}
        for each in CONTROLLER_NAMES:
            try:
                ctl = self.make_controller(each)
            except (ConfigError, ImportError, ValueError, NotImplementedError) as exc:
                self.unavailable[each] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                continue
            first[each] = ctl
            self.available[each] = tuple(ctl.term_names)
        if name not in first:
            raise ConfigError(f"controller {name!r} is not available: {self.unavailable.get(name, 'unknown')}")
        fb_name = self.cfg.fallback_controller
        if fb_name is None:
            return first, None
        if fb_name not in first:
            raise ConfigError(f"{self.config.source}: daemon.fallback_controller: {fb_name!r} is not available: "
                              f"{self.unavailable.get(fb_name, 'unknown')}")
        return first, first[fb_name] if fb_name != name else self.make_controller(fb_name)

    def _build_writer(self, controller: str) -> tuple[TelemetryWriter, str | None]:
        """The telemetry writer and the log path (None: no log), checked before anything runs."""
        options, config, tc = self.options, self.config, self.telemetry_cfg
        start_s = time.time()
        log_path = options.log_path or tc.log_path
        if options.serve and socket_is_live(self.socket_path):
            # another instance holds the socket: refused before any output is looked at
            raise ConfigError(f"another rtctl is listening on {self.socket_path}")
        if log_path is not None:
            log_path = expand_time(log_path, start_s)   # e.g. run-%Y%m%dT%H%M%SZ.csv: one file per start
            check_output_path(log_path, "log", overwrite=options.overwrite)  # before anything runs
        udp = (tc.udp_host, tc.udp_port) if tc.udp_enabled else None
        meta = log_metadata(command="run", config_source=config.source, controller=controller,
                            rate_hz=config.loop.rate_hz, scenario=None, driver=self.driver_name,
                            start_s=start_s)
        writer = TelemetryWriter(self.ring, csv_path=log_path, udp_addr=udp,
                                 udp_every=max(1, round(config.loop.rate_hz / tc.udp_rate_hz)),
                                 gate=self.gate, metadata=meta, overwrite=options.overwrite,
                                 rotate_bytes=int(tc.rotate_mb * 1e6), keep_files=tc.keep_files)
        return writer, log_path

    def status(self) -> dict[str, Any]:
        """The status reply (`rtctl ctl status`)."""
        return daemon_status(self)

    def make_controller(self, name: str) -> Controller:
        c = self.config
        return make_controller(name, c.controllers, c.model, self.period_s, c.limits.current_limit_a)

    def _make_driver(self) -> Driver:
        name = self.driver_name
        if name == "loopback":
            from rtctl.drivers.backends.loopback import LoopbackDriver

            x0 = self.options.initial_position_m
            if x0 is None:
                x0 = self.cfg.loopback_initial_position_m
            if x0 is None:
                x0 = 0.5 * self.config.plant.stroke_m
            if not 0.0 <= x0 <= self.config.plant.stroke_m:
                raise ConfigError(f"initial position {x0 / MM:g} mm is outside the stroke "
                                  f"0..{self.config.plant.stroke_m / MM:g} mm")
            return LoopbackDriver(self.config.plant, self.config.encoder, self.period_s, DisturbanceParams(), x0,
                                  safe_current_a=self.config.limits.safe_current_a)
        from rtctl.drivers.registry import make_driver

        opts = dict(self.config.driver.options) if name == self.config.driver.name else {}
        if self.options.port is not None:
            opts["channel" if name == "can" else "port"] = self.options.port
        return make_driver(name, **opts)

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
            self.writer.open()   # ConfigError (one line) for a log that cannot be written
        except OSError as exc:
            raise ConfigError(f"cannot write the log {self.log_path}: {exc.strerror or exc}") from None
        self.driver.open()
        with rt_os.helper_threads(self.cfg.rt):   # SCHED_FIFO below the loop, when it has it
            self.writer.start()
            self.house.start()

    def _run_loop(self) -> None:
        """The loop in this thread, with the real-time settings applied for its run only."""
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(self.cfg.gil_switch_interval_s)
        # After the helpers started: scheduling and affinity apply to this (the loop's) thread.
        rt_state = self.rt_state = rt_os.apply(self.cfg.rt)
        try:
            duration = self.options.duration_s if self.options.duration_s is not None else math.inf
            for name, why in self.unavailable.items():
                log.info("controller %s not available: %s", name, why)
            log.info("starting: driver %s, controller %s, %g Hz, socket %s, log %s",
                     self.driver_name, self.loop.controller.name, self.config.loop.rate_hz,
                     self.socket_path if self.server is not None else "-", self.log_path or "-")
            self.loop.run(duration)
        finally:
            if rt_state is not None:
                rt_os.restore(rt_state)
            sys.setswitchinterval(switch_interval)
            self.house.stop()

    def _exit_code(self) -> int:
        """Log how the run ended; EXIT_LINK for a lost link, EXIT_FAULT with a fault latched, else 0."""
        res = self.loop.result
        lat = self.loop.latency.summary_us()
        why = f"signal {signal.Signals(self.signal).name}" if self.signal is not None else (
            "stop request" if self.supervisor.stop_requested else "end of duration")
        log.info("stopped (%s): cycles=%d overruns=%d latency_p99_us=%.1f latency_max_us=%.1f "
                 "log_rows=%d dropped_records=%d fault=%s", why, res.cycles, res.overruns, lat["p99"],
                 lat["max"], self.writer.rows_written, self.ring.dropped, self.supervisor.latched)
        if self.ring.dropped:
            log.warning("telemetry: %d records were dropped (ring full): the log has gaps", self.ring.dropped)
        from rtctl.core.exit_codes import EXIT_FAULT, EXIT_LINK

        if self.link_lost:
            return EXIT_LINK
        if self.supervisor.latched is not None:
            return EXIT_FAULT
        return 0


def run_daemon(config: Config, options: RunOptions) -> int:
    """`rtctl run`: build the daemon and run it."""
    return Daemon(config, options).run()
