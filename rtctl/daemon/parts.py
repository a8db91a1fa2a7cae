"""What the daemon behind `rtctl run` is made of (`DaemonParts`), built from a config and the
run's options before anything runs; rtctl/daemon/service.py runs it."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

from rtctl.config import Config, DaemonConfig, TelemetryConfig
from rtctl.controllers import CONTROLLER_NAMES, controller_id, make_controller, term_names_of
from rtctl.controllers.base import Controller
from rtctl.core.params import DisturbanceParams
from rtctl.core.schema import ConfigError
from rtctl.daemon.control_socket import ControlServer
from rtctl.daemon.unix_socket import ControlSocketError, socket_is_live
from rtctl.drivers.base import Driver
from rtctl.reference.program import ReferenceProgram
from rtctl.runtime import rt_os
from rtctl.runtime.clock import MonotonicClock
from rtctl.runtime.loop import ControlLoop
from rtctl.runtime.runaway import RunawayMonitor
from rtctl.runtime.safety import SafetyMonitor
from rtctl.runtime.sdnotify import Notifier
from rtctl.runtime.slack_gate import SlackGate
from rtctl.runtime.supervisor import Supervisor
from rtctl.telemetry.csvlog import check_parts
from rtctl.telemetry.logfile import check_output_path, expand_time, log_metadata
from rtctl.telemetry.udp import udp_target
from rtctl.telemetry.writer import TelemetryRing, TelemetryWriter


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


class DaemonParts:
    """What a daemon is made of, built from a config before anything runs: the driver, the
    controllers, the supervisor, the loop and its safety hooks, the telemetry ring and writer,
    the systemd notifier. The daemon's helpers (requests, status, housekeeping) read it;
    rtctl.daemon.service.Daemon adds the control socket and the run."""

    server: ControlServer | None = None   # the control socket, added by the Daemon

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
        self.safety = SafetyMonitor(config, self.period_s, clock=self.clock)  # the config's `safety:`
        self.supervisor.runaway = RunawayMonitor(self.safety.cfg, self.period_s, self.safety.bounds)
        self.loop = ControlLoop(self.driver, first[name], hold, self.clock, period_s=self.period_s,
                                limits=config.limits, supervisor=self.supervisor,
                                checks=(self.safety,), output_limits=self.safety.limits,
                                timing_check=self.safety.timing, sink=self.ring)
        self.gate = SlackGate(self.loop)
        self.writer, self.log_path = self._build_writer(name)
        self.notifier = Notifier()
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
        # `--log ""` is a mistake (refused below), not "no option given"
        log_path = options.log_path if options.log_path is not None else tc.log_path
        try:
            live = options.serve and socket_is_live(self.socket_path)
        except ControlSocketError as exc:   # EACCES: perhaps another user's daemon; never "stale"
            raise ConfigError(str(exc)) from None
        if live:
            # another instance holds the socket: refused before any output is looked at
            raise ConfigError(f"another rtctl is listening on {self.socket_path}")
        if log_path is not None:
            log_path = expand_time(log_path, start_s)   # e.g. run-%Y%m%dT%H%M%SZ.csv: one file per start
            check_output_path(log_path, "log", overwrite=options.overwrite)  # before anything runs
            if tc.rotate_mb > 0:
                check_parts(log_path, overwrite=options.overwrite)
        # resolved once, now: the writer never waits on a name lookup
        udp = udp_target(tc.udp_host, tc.udp_port) if tc.udp_enabled else None
        meta = log_metadata(command="run", config_source=config.source, controller=controller,
                            rate_hz=config.loop.rate_hz, scenario=None, driver=self.driver_name,
                            start_s=start_s)
        writer = TelemetryWriter(self.ring, csv_path=log_path, udp_addr=udp,
                                 udp_every=max(1, round(config.loop.rate_hz / tc.udp_rate_hz)),
                                 gate=self.gate, metadata=meta, overwrite=options.overwrite,
                                 rotate_bytes=int(tc.rotate_mb * 1e6), keep_files=tc.keep_files)
        return writer, log_path

    def make_controller(self, name: str) -> Controller:
        c = self.config
        return make_controller(name, c.controllers, c.model, self.period_s, c.limits.current_limit_a)

    def _make_driver(self) -> Driver:
        from rtctl.drivers.registry import make_driver

        name = self.driver_name
        opts = dict(self.config.driver.options) if name == self.config.driver.name else {}
        if self.options.port is not None:
            opts["channel" if name == "can" else "port"] = self.options.port
        x0 = self.options.initial_position_m
        if x0 is None:
            x0 = self.cfg.loopback_initial_position_m
        if x0 is None:
            x0 = 0.5 * self.config.plant.stroke_m
        # The world as the config knows it, for a backend that simulates it (its RUN_OPTIONS).
        run = {"plant": self.config.plant, "encoder": self.config.encoder, "period_s": self.period_s,
               "disturbance": DisturbanceParams(), "x0_m": x0, "safe_current_a": self.config.limits.safe_current_a,
               "safe_action": self.config.limits.safe_action}
        try:
            return make_driver(name, run, **opts)
        except ValueError as exc:   # a value the simulated world cannot take: a start outside the stroke
            raise ConfigError(str(exc)) from None
