"""The controller daemon behind `rtctl run`: the control loop in real time, and its helpers.

Threads: the main thread runs the loop (SCHED_FIFO etc. when configured) and takes the
signals; "rtctl-control" serves the control socket; "rtctl-telemetry" writes the log
and the UDP stream; "rtctl-house" logs the supervisor's events, sends the systemd
notifications and warns about dropped records. The helpers time their work into the
loop's sleep (SlackGate) and the interpreter's switch interval is shortened
(`gil_switch_interval_us`), so the spin margin absorbs any wait for the interpreter lock.

The feedback checks, output limits and overrun check are the config's `safety:` section
(rtctl.safety.SafetyMonitor in the loop's hooks). The loopback plant in the daemon starts at `daemon.loopback_initial_position_mm`
(default: mid-stroke; `rtctl run --initial-position-mm`) with no disturbance. The
daemon arms at start and holds the measured position until a reference request;
`rtctl ctl reference --scenario NAME` plays a scenario's reference (after a min-snap
lead-in from the current reference) and, on the loopback plant only, switches that
scenario's disturbance on from the moment its reference starts.
SIGTERM / SIGINT: the next cycle sends the safe current, the log is flushed, exit 0.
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
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from rtctl.drivers.base import Driver
from rtctl.drivers.protocol import device_fault_names
from rtctl.params import DisturbanceParams
from rtctl import rt_os
from rtctl.clock import MonotonicClock
from rtctl.config import Config, DaemonConfig, TelemetryConfig
from rtctl.control_socket import ControlServer, ControlSocketError, RequestError, socket_is_live
from rtctl.controllers import CONTROLLER_NAMES, make_controller, term_names_of
from rtctl.controllers.base import Controller
from rtctl.logfile import check_output_path, expand_time, log_metadata
from rtctl.loop import ControlLoop, SlackGate
from rtctl.reference import RefSample
from rtctl.safety import RunawayMonitor, SafetyMonitor
from rtctl.scenario import load_scenario, make_reference  # imported here, not by the first request
from rtctl.schema import ConfigError
from rtctl.sdnotify import Notifier, status_for_event
from rtctl.supervisor import FAULT, STATE_NAMES, STOPPING, ReferenceProgram, Supervisor, controller_id
from rtctl.telemetry_writer import TelemetryRing, TelemetryWriter
from rtctl.units import MM

log = logging.getLogger("rtctl.daemon")

COMMANDS = ("status", "switch", "reference", "stop", "reset")
START_CYCLES = 20   # the control socket is served from this cycle on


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


def loop_healthy(d_cycles: int, d_overruns: int, max_miss_fraction: float) -> bool:
    """Healthy when the loop cycled since the last look and missed at most `max_miss_fraction`
    of the deadlines in between (the watchdog is pinged only then)."""
    if d_cycles <= 0:
        return False
    return d_overruns <= max_miss_fraction * (d_cycles + d_overruns)


class Daemon:
    """Builds the loop and its helpers from a config; `run()` runs until stopped."""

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
        # Build every controller once: learns which are available and their term names.
        self.available: dict[str, tuple[str, ...]] = {}
        self.unavailable: dict[str, str] = {}
        first: dict[str, Controller] = {}
        for name in CONTROLLER_NAMES:
            try:
                ctl = self.make_controller(name)
            except (ConfigError, ImportError, ValueError, NotImplementedError) as exc:
                self.unavailable[name] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                continue
            first[name] = ctl
            self.available[name] = tuple(ctl.term_names)
        name = options.controller or self.cfg.controller
        if name not in first:
            raise ConfigError(f"controller {name!r} is not available: {self.unavailable.get(name, 'unknown')}")
        fallback = None
        if self.cfg.fallback_controller is not None:
            fb_name = self.cfg.fallback_controller
            if fb_name not in first:
                raise ConfigError(f"{config.source}: daemon.fallback_controller: {fb_name!r} is not available: "
                                  f"{self.unavailable.get(fb_name, 'unknown')}")
            fallback = first[fb_name] if fb_name != name else self.make_controller(fb_name)
        self.supervisor = Supervisor(fallback=fallback, stop_on_fault=False,
                                     reset_healthy_cycles=math.ceil(self.cfg.reset_healthy_s / self.period_s))
        # every controller's term columns, available or not: one column set for every log
        self.ring = TelemetryRing(self.telemetry_cfg.ring_records,
                                  {controller_id(n): term_names_of(n) for n in CONTROLLER_NAMES})
        self.clock = MonotonicClock(self.cfg.spin_s)
        hold = ReferenceProgram(None, self.cfg.setpoint_speed_m_s)
        self.supervisor.request_reference(hold)  # committed at cycle 0: hold where the piston is
        truth = getattr(self.driver, "truth", None)
        self.safety = SafetyMonitor(config, self.period_s, self.driver)  # the config's `safety:`
        self.supervisor.runaway = RunawayMonitor(self.safety.cfg, self.period_s)
        self.loop = ControlLoop(self.driver, first[name], hold, self.clock, period_s=self.period_s,
                                limits=config.limits, truth=truth, supervisor=self.supervisor,
                                checks=(self.safety,), output_limits=self.safety.limits,
                                timing_check=self.safety.timing, sink=self.ring)
        self.gate = SlackGate(self.loop)
        start_s = time.time()
        log_path = options.log_path or self.telemetry_cfg.log_path
        if options.serve and socket_is_live(self.socket_path):
            # another instance holds the socket: refused before any output is looked at
            raise ConfigError(f"another rtctl is listening on {self.socket_path}")
        if log_path is not None:
            log_path = expand_time(log_path, start_s)   # e.g. run-%Y%m%dT%H%M%SZ.csv: one file per start
            check_output_path(log_path, "log", overwrite=options.overwrite)  # before anything runs
        tc = self.telemetry_cfg
        udp = (tc.udp_host, tc.udp_port) if tc.udp_enabled else None
        meta = log_metadata(command="run", config_source=config.source, controller=name,
                            rate_hz=config.loop.rate_hz, scenario=None, driver=self.driver_name,
                            start_s=start_s)
        self.writer = TelemetryWriter(self.ring, csv_path=log_path, udp_addr=udp,
                                      udp_every=max(1, round(config.loop.rate_hz / tc.udp_rate_hz)),
                                      gate=self.gate, metadata=meta, overwrite=options.overwrite,
                                      rotate_bytes=int(tc.rotate_mb * 1e6), keep_files=tc.keep_files)
        self.log_path = log_path
        self.server = ControlServer(self.socket_path, self.handle, gate=self.gate) if options.serve else None
        self.notifier = Notifier()
        self._house_stop = threading.Event()
        self._house: threading.Thread | None = None
        self._ready_sent = False
        self.signal: int | None = None
        self.link_lost = False
        self.rt_state: rt_os.RtState | None = None

    # --- construction ---------------------------------------------------------------------

    def make_controller(self, name: str) -> Controller:
        c = self.config
        return make_controller(name, c.controllers, c.model, self.period_s, c.limits.current_limit_a)

    def _make_driver(self) -> Driver:
        name = self.driver_name
        if name == "loopback":
            from rtctl.drivers.loopback import LoopbackDriver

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

    # --- control requests (control-socket thread) --------------------------------------------

    def handle(self, req: Mapping[str, Any]) -> dict[str, Any]:
        """Validate and serve one request; RequestError for anything malformed or refused."""
        cmd = req["cmd"]
        if cmd == "status":
            _only(req, ())
            return self.status()
        if cmd == "switch":
            _only(req, ("controller",))
            return self._switch(req.get("controller"))
        if cmd == "reference":
            _only(req, ("position_mm", "scenario"))
            return self._reference(req)
        if cmd == "stop":
            _only(req, ())
            self.supervisor.request_stop()
            return {"state": STATE_NAMES[STOPPING]}
        if cmd == "reset":
            _only(req, ())
            return self._reset()
        raise RequestError(f"unknown cmd {cmd!r}; one of {', '.join(COMMANDS)}")

    def _wait(self, request: Any, what: str) -> None:
        if not request.wait(self.cfg.request_timeout_s):
            raise RequestError(f"{what}: the loop did not take the request within "
                               f"{self.cfg.request_timeout_s:g} s")
        if request.error is not None:
            raise RequestError(f"{what}: {request.error}")

    def _check_live(self) -> None:
        if self.supervisor.state == STOPPING or self.supervisor.stop_requested:
            raise RequestError("the daemon is stopping")

    def _check_not_faulted(self, what: str) -> None:
        sup = self.supervisor
        if sup.state == FAULT:
            raise RequestError(f"{what}: refused, the daemon is faulted ({sup.fault}); the valve stays at "
                               "the safe current until `rtctl ctl reset`")

    def _switch(self, name: Any) -> dict[str, Any]:
        if not isinstance(name, str) or name not in CONTROLLER_NAMES:
            raise RequestError(f'switch: "controller" must be one of {", ".join(CONTROLLER_NAMES)}; got {name!r}')
        if name not in self.available:
            raise RequestError(f"switch: {name} is not available: {self.unavailable.get(name, '')}")
        self._check_live()
        try:
            ctl = self.make_controller(name)  # built here, not in the loop
        except (ConfigError, ValueError) as exc:
            raise RequestError(f"switch: cannot build {name}: {exc}") from None
        req = self.supervisor.request_switch(ctl)
        self._wait(req, "switch")
        return {"controller": name, "cycle": req.cycle}

    def _reference(self, req: Mapping[str, Any]) -> dict[str, Any]:
        has_pos, has_scn = "position_mm" in req, "scenario" in req
        if has_pos == has_scn:
            raise RequestError('reference: give exactly one of "position_mm" or "scenario"')
        self._check_live()
        self._check_not_faulted("reference")
        speed = self.cfg.setpoint_speed_m_s
        on_commit = None
        if has_pos:
            x = req["position_mm"]
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise RequestError(f'reference: "position_mm" must be a number, got {x!r}')
            if not 0.0 <= x * MM <= self.stroke_m:
                raise RequestError(f"reference: {x:g} mm is outside the stroke 0..{self.stroke_m / MM:g} mm")
            program = ReferenceProgram(x * MM, speed)
        else:
            name = req["scenario"]
            if not isinstance(name, str) or not name:
                raise RequestError(f'reference: "scenario" must be a name or a path, got {name!r}')
            try:
                scenario = load_scenario(name, self.stroke_m)
                then = make_reference(scenario.reference, self.period_s)
            except (ConfigError, ValueError) as exc:
                raise RequestError(f"reference: {exc}") from None
            start = RefSample()
            then.sample(0.0, start)
            program = ReferenceProgram(start.x_m, speed, then, label=f"scenario {scenario.name}")
            if hasattr(self.driver, "start_disturbance"):
                dist = scenario.disturbance

                def on_commit(t_s: float, loop: Any, dist: DisturbanceParams = dist) -> None:
                    # Runs in the loop at commit: the force starts with the scenario's reference.
                    device_t = loop.driver.feedback.device_time_s
                    loop.driver.start_disturbance(dist, device_t + program.move_s)
        r = self.supervisor.request_reference(program, on_commit)
        self._wait(r, "reference")
        return {"reference": program.label, "cycle": r.cycle, "move_s": program.move_s}

    def _reset(self) -> dict[str, Any]:
        sup = self.supervisor
        if sup.state != FAULT:
            raise RequestError(f"reset: not in fault (state {STATE_NAMES[sup.state]})")
        cleared = sup.fault
        r = sup.request_reset(ReferenceProgram(None, self.cfg.setpoint_speed_m_s))
        self._wait(r, "reset")
        return {"state": STATE_NAMES[sup.state], "cleared": cleared, "cycle": r.cycle}

    def status(self) -> dict[str, Any]:
        loop, sup, w = self.loop, self.supervisor, self.writer
        res = loop.result
        ds = self.driver.status()
        bits = self.driver.feedback.device_faults if hasattr(self.driver, "feedback") else 0
        return {
            "controller": loop.controller.name,
            "state": STATE_NAMES[sup.state],
            "cycles": res.cycles,
            "overruns": res.overruns,
            "t_s": loop.t_s,
            "rate_hz": self.config.loop.rate_hz,
            "latency_us": loop.latency.summary_us(),
            "compute_us": loop.compute.summary_us(),
            "position_mm": loop.y_m / MM,
            "reference_mm": loop.ref.x_m / MM,
            "current_ma": loop.u_out_a * 1e3,   # commanded in the last cycle (safe in a fault)
            "reference": getattr(loop.reference, "label", type(loop.reference).__name__),
            "fault": sup.fault,
            "faults": [{"t_s": t, "cycle": c, "cause": cause} for t, c, cause in list(sup.faults)],
            "device_faults": device_fault_names(bits),
            "switches": sup.switches,
            "fallbacks": sup.fallbacks,
            "fallback": _fallback_status(sup.fallback_info),
            "runaway": sup.first_runaway,
            "controllers": sorted(self.available, key=CONTROLLER_NAMES.index),
            "driver": {"name": ds.name, "open": ds.open, "frames_rx": ds.frames_rx, "frames_tx": ds.frames_tx,
                       "crc_errors": ds.crc_errors, "decode_errors": ds.decode_errors,
                       "last_error": ds.last_error},
            "telemetry": {"log": self.log_path, "dropped_records": self.ring.dropped,
                          "rows_written": w.rows_written, "udp_sent": w.udp_sent,
                          "udp_errors": w.udp_errors, "error": w.error},
        }

    # --- housekeeping thread ------------------------------------------------------------------

    def _drain_events(self) -> None:
        events = self.supervisor.events
        while not events.empty():
            ev = events.get_nowait()
            level = logging.WARNING if ev.kind in ("fault", "fallback", "refused") else logging.INFO
            log.log(level, "%s at t=%.3f s (cycle %d): %s", ev.kind, ev.t_s, ev.cycle, ev.message)
            status = status_for_event(ev.kind, ev.message, self.loop.controller.name)
            if status is not None and self._ready_sent:   # before READY=1, READY's STATUS says it
                self.notifier.status(status)   # `systemctl status rtctl` shows every state change

    def _housekeeping(self) -> None:
        n = self.notifier
        interval = 0.25
        if n.watchdog_enabled:
            interval = min(interval, n.watchdog_interval_s / 4.0)
        res = self.loop.result
        last_cycles = last_overruns = 0
        last_dropped = 0
        ready = False
        unhealthy_logged = False
        shown_fault: str | None = None
        link_failing = False
        sup = self.supervisor
        # Start-up work off the first cycles: requests queued while the daemon started (in the
        # socket's backlog) are served only once the loop has run START_CYCLES cycles.
        while self.server is not None and res.cycles < START_CYCLES and not self._house_stop.wait(0.005):
            pass
        if self.server is not None and not self._house_stop.is_set():
            self.server.start()
        while not self._house_stop.wait(interval):
            self.gate.wait(300e-6)
            self._drain_events()
            fault = sup.fault
            if fault != shown_fault:
                shown_fault = fault
                n.status(f"faulted: {fault}" if fault is not None else
                         f"running {self.loop.controller.name} at {self.config.loop.rate_hz:g} Hz")
            # The driver failing in every cycle since the last look (whatever fault was latched
            # first): the link is gone, and only a restart reopens it.
            failing = sup.healthy_cycles == 0 and (sup.last_cause or "").startswith("link:")
            if failing and link_failing and not sup.stop_requested:
                log.error("link lost (%s): stopping", sup.last_cause)
                self.link_lost = True
                n.status(f"faulted: {sup.last_cause}")
                sup.request_stop()
            link_failing = failing
            cycles, overruns = res.cycles, res.overruns
            if not ready and cycles > 0:
                ready = True
                n.ready(f"running {self.loop.controller.name} at {self.config.loop.rate_hz:g} Hz")
                self._ready_sent = True
                log.info("running: %s at %g Hz on %s", self.loop.controller.name, self.config.loop.rate_hz,
                         self.driver_name)
            healthy = loop_healthy(cycles - last_cycles, overruns - last_overruns,
                                   self.cfg.watchdog_max_miss_fraction)
            if ready and healthy and self.loop.running:
                n.watchdog()
                unhealthy_logged = False
            elif ready and self.loop.running and not unhealthy_logged:
                log.warning("loop unhealthy (%d cycles, %d missed deadlines in %.2f s): no watchdog ping",
                            cycles - last_cycles, overruns - last_overruns, interval)
                unhealthy_logged = True
            last_cycles, last_overruns = cycles, overruns
            if self.ring.dropped != last_dropped:
                log.warning("telemetry: %d records dropped so far (ring full)", self.ring.dropped)
                last_dropped = self.ring.dropped

    def _stop_housekeeping(self) -> None:
        self._house_stop.set()
        if self._house is not None:
            self._house.join(2.0)
            self._house = None

    # --- run ----------------------------------------------------------------------------------

    def _on_signal(self, signum: int, frame: object) -> None:
        self.signal = signum
        self.supervisor.request_stop()

    def run(self) -> int:
        """Run until stopped (signal, `rtctl ctl stop`, or the duration); 0 when it ended cleanly."""
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        switch_interval = sys.getswitchinterval()
        rt_state: rt_os.RtState | None = None
        try:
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
            self.writer.start()
            self._house = threading.Thread(target=self._housekeeping, name="rtctl-house", daemon=True)
            self._house.start()
            sys.setswitchinterval(self.cfg.gil_switch_interval_s)
            # After the helpers started: scheduling and affinity apply to this (the loop's) thread.
            rt_state = self.rt_state = rt_os.apply(self.cfg.rt)
            duration = self.options.duration_s if self.options.duration_s is not None else math.inf
            for name, why in self.unavailable.items():
                log.info("controller %s not available: %s", name, why)
            log.info("starting: driver %s, controller %s, %g Hz, socket %s, log %s",
                     self.driver_name, self.loop.controller.name, self.config.loop.rate_hz,
                     self.socket_path if self.server is not None else "-", self.log_path or "-")
            try:
                self.loop.run(duration)
            finally:
                if rt_state is not None:
                    rt_os.restore(rt_state)
                sys.setswitchinterval(switch_interval)
                self._stop_housekeeping()
            self._drain_events()      # the last STATUS= lines (a fault, ...) before STOPPING=1
            self.notifier.status(status_for_event("stop", "", self.loop.controller.name) or "stopping")
            self.notifier.stopping()  # the valve is at the safe current now
        finally:
            self.driver.close()
            if self.server is not None:
                self.server.stop()
            self.writer.stop()
            self._stop_housekeeping()
            self._drain_events()
            self.notifier.close()
            for s, h in previous.items():
                signal.signal(s, h)
        res = self.loop.result
        lat = self.loop.latency.summary_us()
        why = f"signal {signal.Signals(self.signal).name}" if self.signal is not None else (
            "stop request" if self.supervisor.stop_requested else "end of duration")
        log.info("stopped (%s): cycles=%d overruns=%d latency_p99_us=%.1f latency_max_us=%.1f "
                 "log_rows=%d dropped_records=%d fault=%s", why, res.cycles, res.overruns, lat["p99"],
                 lat["max"], self.writer.rows_written, self.ring.dropped, self.supervisor.fault)
        if self.ring.dropped:
            log.warning("telemetry: %d records were dropped (ring full): the log has gaps", self.ring.dropped)
        from rtctl.exit_codes import EXIT_FAULT, EXIT_LINK

        if self.link_lost:
            return EXIT_LINK
        if self.supervisor.fault is not None:
            return EXIT_FAULT
        return 0


def _fallback_status(info: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """`fallback` in the status: the controller in charge, why, since which cycle (None: none)."""
    if info is None:
        return None
    return {"controller": info["controller"], "cause": info["cause"], "cycle": info["cycle"]}


def _only(req: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in req:
        if key != "cmd" and key not in allowed:
            raise RequestError(f"{req['cmd']}: unknown key {key!r}"
                               + (f"; allowed: {', '.join(allowed)}" if allowed else ""))


def run_daemon(config: Config, options: RunOptions) -> int:
    """`rtctl run`: build the daemon and run it."""
    return Daemon(config, options).run()
