"""Virtual DSP: the simulated servo behind the real wire protocol, in its own real-time loop.

    rtctl dsp --transport serial --port pty          # makes a pty, prints its path
    rtctl dsp --transport serial --port /dev/ttyUSB0 --baud 921600
    rtctl dsp --transport slcan --port pty           # an slcan adapter on a pty
    rtctl dsp --transport can --interface socketcan --channel vcan0

(`python -m rtctl.hil.dsp ...` is the same command.) The loop runs on absolute deadlines of
time.monotonic at `--loop-rate-hz`: it drains the link, applies the last valid command
(zero-order hold), steps the plant one period, and sends FEEDBACK every 1/feedback-rate and
HEARTBEAT every 1/heartbeat-rate. Its watchdog: while ENABLED, no valid new command for
`--watchdog-ms` latches FAULT_WATCHDOG and enters SAFE_FAULT, which only a command with
enable = 0 (then enable = 1) leaves. Outside ENABLED the device runs its safe action
(`--safe-action`, default the config's limits.safe_action: hold, center or zero-current).

Events (ready, state changes, exit) are printed as one `dsp: key=value ...` line each.

This module is the program behind `rtctl dsp` (rtctl/commands/dsp.py parses its options into
DspOptions; this is the only part that reads an rtctl config); the simulated servo (device
logic, plant, encoder, disturbance) is rtctl.hil.plant.servo, the firmware and its loop
rtctl.hil.dsp.runner, the links rtctl.hil.dsp.links over the ports of rtctl.hil.dsp.ports,
the injected faults rtctl.hil.dsp.faults.
"""

from __future__ import annotations

import signal
import sys
import dataclasses
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rtctl.drivers.wire import protocol
from rtctl.hil.plant.faults import FaultSpec
from rtctl.hil.dsp.faults import FaultyLink
from rtctl.hil.dsp.links import CanLink, SerialLink, SlcanLink
from rtctl.hil.dsp.ports import open_port
from rtctl.hil.dsp.runner import DspCore, DspSettings, Link, run
from rtctl.hil.dsp.wiring import Wiring, apply as apply_wiring
from rtctl.runtime import rt_os
from rtctl.config.daemon import RtSettings
from rtctl.config import Config
from rtctl.core.params import DisturbanceParams, HydraulicParams
from rtctl.core.safe_action import SAFE_ACTIONS, SafeAction
from rtctl.core.schema import ConfigError
from rtctl.core.units import MM

__all__ = ["DspOptions", "make_core", "open_dsp", "serve", "CanLink", "SerialLink", "SlcanLink", "DspCore",
           "DspSettings", "run"]


@dataclass(frozen=True)
class DspOptions:
    """What the virtual DSP is started with (SI units; None: the config's value)."""

    transport: str                      # serial, slcan or can
    config: str | None = None           # rtctl config: a path or a shipped name (default testbed.yaml)
    port: str | None = None             # serial/slcan: a device path, pyserial URL or "pty"
    baud: int | None = None
    interface: str | None = None        # can: python-can interface
    channel: str | None = None
    bitrate: int | None = None
    node_id: int | None = None
    loop_rate_hz: float = 1000.0        # the plant's step rate
    feedback_rate_hz: float | None = None
    heartbeat_rate_hz: float = 10.0
    watchdog_s: float = 0.1
    initial_position_m: float | None = None   # None: mid-stroke
    force_n: float = 0.0                # constant disturbance force
    safe_action: str | None = None      # None: the config's limits.safe_action
    duration_s: float | None = None     # None: until SIGTERM/SIGINT
    faults: Sequence[FaultSpec] = ()
    seed: int = 0                       # of the injected bit errors
    sched_fifo_priority: int = 0        # 0: off
    wiring: Wiring = Wiring()           # as designed; a first day's rig: rtctl.hil.dsp.wiring
    null_bias_a: float | None = None    # the valve's null bias (None: the config's plant)


def make_core(send: Callable[[int, bytes], None], settings: DspSettings | None = None,
              config_path: str | None = None, **kw: object) -> DspCore:
    """A DspCore with the plant and encoder of an rtctl config (default: testbed.yaml)."""
    from rtctl.config import default_config_path, load_config

    cfg = load_config(config_path or default_config_path())
    s = settings or DspSettings(feedback_rate_hz=min(cfg.loop.rate_hz, 1000.0),
                                safe_current_a=cfg.limits.safe_current_a,
                                safe_action=cfg.limits.safe_action)
    return DspCore(cfg.plant, cfg.encoder, s, send, **kw)  # type: ignore[arg-type]


def _safe_action(cfg: Config, name: str | None) -> SafeAction:
    """The config's safe action, or another action with the config's hold law."""
    sa = cfg.limits.safe_action
    return sa if name is None else dataclasses.replace(sa, action=SAFE_ACTIONS[name])


def open_dsp(o: DspOptions) -> tuple[DspCore, Link]:
    """The core on the config's plant and its link, opened (ConfigError for what the options
    or the config get wrong; the port's or bus's own error when it cannot be opened)."""
    from rtctl.config import default_config_path, load_config

    cfg = load_config(o.config or default_config_path())
    # mid-stroke by default: a piston resting on an end stop raises FAULT_END_STOP at the first sample
    x0 = cfg.plant.stroke_m / 2 if o.initial_position_m is None else o.initial_position_m
    if not 0.0 <= x0 <= cfg.plant.stroke_m:
        raise ConfigError(f"--initial-position-mm {x0 / MM:g}: outside the stroke, "
                          f"0..{cfg.plant.stroke_m / MM:g} mm")
    opts = dict(cfg.driver.options)
    node_id = o.node_id if o.node_id is not None else int(opts.get("node_id", 1))
    feedback_hz = o.feedback_rate_hz or min(cfg.loop.rate_hz, o.loop_rate_hz)
    for name, hz in (("--feedback-rate-hz", feedback_hz), ("--heartbeat-rate-hz", o.heartbeat_rate_hz)):
        if hz > o.loop_rate_hz:
            raise ConfigError(f"{name} {hz:g}: above the DSP's loop rate (--loop-rate-hz {o.loop_rate_hz:g})")
    settings = DspSettings(
        node_id=node_id, loop_rate_hz=o.loop_rate_hz, feedback_rate_hz=feedback_hz,
        heartbeat_rate_hz=o.heartbeat_rate_hz, watchdog_s=o.watchdog_s,
        safe_current_a=cfg.limits.safe_current_a, safe_action=_safe_action(cfg, o.safe_action),
        x0_m=x0)
    if o.transport == "can":
        channel = o.channel or opts.get("channel")
        if not channel:
            raise ConfigError("--channel is required for --transport can")
        link: Link = CanLink(o.interface or str(opts.get("interface", "socketcan")), str(channel),
                             o.bitrate or opts.get("bitrate"), node_id)
    else:
        if not o.port:
            raise ConfigError(f"--port is required for --transport {o.transport}")
        port, path = open_port(o.port, o.baud or int(opts.get("baud", 921600)))
        link = SerialLink(port, path) if o.transport == "serial" else SlcanLink(port, path, node_id)
    try:
        core = DspCore(_plant(cfg, o), cfg.encoder, settings, link.send,
                       disturbance=DisturbanceParams(constant_n=o.force_n), on_event=_print_event)
        apply_wiring(core.servo, o.wiring)
        if o.faults:
            link = FaultyLink(link, core, list(o.faults), o.seed)
    except ValueError:
        link.close()
        raise
    return core, link


def _plant(cfg: Config, o: DspOptions) -> HydraulicParams:
    """The config's plant, with the valve's null bias of the options (ConfigError if beyond rated)."""
    plant = cfg.plant
    if o.null_bias_a is None:
        return plant
    if abs(o.null_bias_a) > plant.rated_current_a:
        raise ConfigError(f"--null-bias-ma {o.null_bias_a / 1e-3:g}: beyond the valve's rated "
                          f"{plant.rated_current_a / 1e-3:g} mA")
    return dataclasses.replace(plant, valve_null_bias_a=o.null_bias_a)


def _print_event(line: str) -> None:
    print(f"dsp: {line}", flush=True)


def serve(core: DspCore, link: Link, o: DspOptions) -> None:
    """Run the DSP until SIGTERM/SIGINT or `o.duration_s`, printing its events; close the link.
    Raises what the link raised (OSError, DriverError, ValueError) after the exit line."""
    if o.sched_fifo_priority:   # before `run` starts its threads: they inherit the policy
        rt_os.apply(RtSettings(sched_fifo_priority=o.sched_fifo_priority, gc_freeze=False))  # warns if refused
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    s = core.settings
    _print_event(f"event=ready transport={link.kind} port={link.path} node={s.node_id} "
                 f"loop_hz={s.loop_rate_hz:g} feedback_hz={core.param(protocol.PARAM_FEEDBACK_RATE_HZ):g} "
                 f"heartbeat_hz={core.param(protocol.PARAM_HEARTBEAT_RATE_HZ):g} "
                 f"watchdog_s={s.watchdog_s:g}")
    try:
        run(core, link, stop, o.duration_s)
    finally:
        link.close()
        device = core.device
        _print_event(f"event=exit rx_ok={device.rx_ok} rx_errors={device.rx_errors} watchdog_trips="
                     f"{device.watchdog_trips} overruns={core.overruns} plant_periods={core.plant_steps}")


def main(argv: Sequence[str] | None = None) -> int:
    """`rtctl dsp ARGS` (the options are rtctl/commands/dsp.py's)."""
    from rtctl.cli import main as rtctl_main

    return rtctl_main(["dsp", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
