"""The steps of `rtctl commission` in order, each recorded (RIG.commission.json) and its
result written into the rig config before the next starts."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from rtctl.drivers.base import Driver

# The keys each step writes into the rig config, from its result.
WRITES = {
    "polarity": lambda r: {("driver", "current_sign"): r["current_sign"], ("driver", "position_sign"): r["position_sign"]},
    "zero": lambda r: {("driver", "position_offset_mm"): round(r["position_offset_mm"], 4)},
    "null-bias": lambda r: {("model", "valve_null_bias_ma"): round(r["null_bias_ma"], 4),
                            ("limits", "safe_current_ma"): round(r["safe_current_ma"], 4)},
}


def _record(step: str, result: dict, rig: Path, state_path: Path, state: dict) -> None:
    from rtctl.commands.commission import stamp
    from rtctl.commission.rigfile import update

    state[step] = {"at": stamp(), **result}
    if step in WRITES:
        update(rig, WRITES[step](result), f"rtctl commission, {step}, {state[step]['at']}")
    state_path.write_text(json.dumps(state, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def _ask_moved(args: argparse.Namespace) -> Callable[[], str]:
    def moved() -> str:
        if args.moved:
            return args.moved
        while True:
            a = input("Which way did the nozzle move on the FIRST pulse? [extend/retract] ").strip().lower()
            if a in ("extend", "retract"):
                return a
    return moved


def _link(driver, pending: list[str]) -> dict:
    """The handshake's version and the board's parameters; refused while its safe action
    could run away on a valve of unknown polarity."""
    from rtctl.commission.motion import CommissionError
    from rtctl.drivers.wire import protocol as P

    import time

    params = {P.PARAM_NAMES[pid]: driver.request_param(pid) for pid in P.PARAM_NAMES}
    end = time.monotonic() + 3.0 / params["heartbeat_rate_hz"]   # one due, one arriving, one spare
    while driver.device_state < 0 and time.monotonic() < end:
        driver.read()
        time.sleep(0.001)
    if "polarity" in pending and params["safe_action"] != 0:
        raise CommissionError(f"the board's safe action is {int(params['safe_action'])} (not zero-current): on a "
                              "valve of unknown polarity its hold may drive the wrong way; set the board's "
                              "parameter 10 to 0 until commissioning is done (docs/commissioning.md)")
    return {"firmware": ".".join(map(str, driver.version[1:])), "protocol": driver.version[0],
            "state": P.STATE_NAMES.get(driver.device_state, driver.device_state),
            "faults": P.device_fault_names(driver.feedback.device_faults), "parameters": params}


def _open(config, args: argparse.Namespace) -> Driver:
    """The config's driver, raw: no sign, no offset (the steps measure the wiring as it is)."""
    from rtctl.drivers.registry import make_driver

    opts = dict(config.driver.options, current_sign=1, position_sign=1, position_offset_mm=0.0)
    if args.port:
        opts["channel" if config.driver.name == "can" else "port"] = args.port
    driver = make_driver(config.driver.name, **opts)
    driver.open()
    return driver


def run_steps(args, rig: Path, config, limits, state_path: Path, state: dict, pending: list[str]) -> int:
    """Run the pending steps; the exit code."""
    from rtctl.commands.common import error
    from rtctl.commission import motion, realtime
    from rtctl.core.exit_codes import EXIT_FAULT

    moving = [s for s in pending if s not in ("realtime",)]
    driver = _open(config, args) if moving else None   # first: a wrong port costs no real-time check
    if "realtime" in pending:
        v = realtime.measure(config, args.realtime_s)
        _record("realtime", v.as_dict(), rig, state_path, state)
        print(f"realtime: {v.line()}", file=sys.stderr)
    if driver is None:
        return 0
    rig_ = None
    try:
        if "link" in moving:
            _record("link", _link(driver, moving), rig, state_path, state)
        o = config.driver.options
        wiring = motion.Wiring(int(o.get("current_sign", 1)), int(o.get("position_sign", 1)),
                               float(o.get("position_offset_mm", 0.0)) * 1e-3)
        rig_ = motion.Rig(driver, limits, wiring, config.plant.spool_time_constant_s)
        steps = {"polarity": lambda: motion.polarity(rig_, _ask_moved(args)), "zero": lambda: motion.zero(rig_),
                 "null-bias": lambda: motion.null_bias(rig_), "jog": lambda: motion.jog(rig_)}
        for step in [s for s in moving if s in steps]:
            result = steps[step]()
            _record(step, result, rig, state_path, state)
            print(f"{step}: {_brief(step, result)}", file=sys.stderr)
    except motion.CommissionError as exc:
        error(str(exc))
        return EXIT_FAULT
    finally:
        _safe_close(rig_, driver)
    return 0


def _safe_close(rig, driver) -> None:
    """enable = 0 (the board's safe action), then close; never raises."""
    try:
        if rig is not None:
            rig.stop()
        else:
            for _ in range(3):
                driver.write(0.0, False)
    except Exception:  # noqa: BLE001 - the link may be what failed
        pass
    driver.close()


def _brief(step: str, r: dict) -> str:
    return {
        "polarity": lambda: f"pulse {r['pulse_ma']:.3g} mA moved {r['travel_mm']:+.2f} mm of counts, operator: "
                            f"{r['moved']} -> current_sign {r['current_sign']}, position_sign {r['position_sign']}",
        "zero": lambda: f"retracted stop at {r['counts_at_stop']:.0f} counts -> position_offset_mm "
                        f"{r['position_offset_mm']:.3f}",
        "null-bias": lambda: f"null bias {r['null_bias_ma']:+.4f} mA (safe current {r['safe_current_ma']:+.4f} mA)",
        "jog": lambda: f"window {r['window_mm'][0]:.1f}-{r['window_mm'][1]:.1f} mm reached in {r['reached_s']} s",
    }.get(step, lambda: json.dumps(r))()


def summary(rig: Path, state: dict) -> str:
    """What each step found and what was written."""
    from rtctl.commission import STEPS

    lines = [f"commissioning of {rig} (record: {rig.name}.commission.json)"]
    for step in STEPS:
        r = state.get(step)
        if r is None:
            lines.append(f"  {step:10s} not done")
        elif step == "realtime":
            lines.append(f"  {step:10s} {r['verdict']}: max {r['max_us']:.0f} us late (allowed "
                         f"{r['blind_at_limit_ms']:.1f} ms at the current limit, {r['blind_at_rest_ms']:.1f} ms at rest)")
        elif step == "link":
            lines.append(f"  {step:10s} firmware {r['firmware']}, protocol {r['protocol']}, {r['state']}")
        else:
            written = ", ".join(f"{s}.{k} = {v}" for (s, k), v in WRITES[step](r).items()) if step in WRITES else ""
            lines.append(f"  {step:10s} {_brief(step, r)}" + (f"; wrote {written}" if written else ""))
    return "\n".join(lines)
