"""`rtctl conformance`: a device checked against the wire protocol, rule by rule
(docs/conformance.md). The session (session.py) talks over a raw link (link.py); the rules
(rules.py) judge what the device sends back."""

from __future__ import annotations

from collections.abc import Sequence

from rtctl.conformance.rules import RULES, Result, Rig, run_rule
from rtctl.conformance.session import Session
from rtctl.drivers.wire import protocol

__all__ = ["RULES", "Result", "Rig", "rig_of", "run_conformance"]


def rig_of(config) -> Rig:
    """What the rules expect of the rig, from its config (rtctl.config.Config)."""
    from rtctl.controllers.model import third_order_model

    sa = config.limits.safe_action
    return Rig(resolution_m=config.encoder.resolution_m,
               velocity_gain_m_s_per_a=third_order_model(config.model).velocity_gain_m_s_per_a,
               spool_time_constant_s=config.plant.spool_time_constant_s, hold_gain_a_per_m=sa.gain_a_per_m,
               hold_integral_a_per_m_s=sa.integral_a_per_m_s, hold_limit_a=sa.limit_a)


def run_conformance(link, rig: Rig, names: Sequence[str] = tuple(RULES),
                    answer_timeout_s: float = 1.0) -> list[Result]:
    """Each rule of `names` on the device behind `link`, in the documented order. The
    parameters are read first: every other rule's bounds are the device's own."""
    s = Session(link, answer_timeout_s=answer_timeout_s)
    s.listen(0.05)    # the receiver synchronises on the first delimiter
    for pid in protocol.PARAM_NAMES:
        value = s.param(pid)
        if value is None:
            break           # a device that does not answer one will not answer the rest
        s.params[pid] = value
    if len(s.params) < len(protocol.PARAM_NAMES) or not s.wait(lambda: bool(s.hb), 1.0):
        return [Result(n, "fail" if n == "parameters" else "inconclusive",
                       "the device does not answer its parameters or send HEARTBEAT") for n in names]
    ordered = [n for n in RULES if n in names]
    if not s.wait(lambda: bool(s.fb), 1.0):   # framing says why; nothing else can be judged
        return [run_rule(n, s, rig) if n in ("version", "parameters", "framing")
                else Result(n, "inconclusive", "no valid FEEDBACK") for n in ordered]
    try:
        return [run_rule(n, s, rig) for n in ordered]
    finally:   # also on Ctrl-C: the device back to its safe action, not left to its watchdog
        for _ in range(3):
            s.command(False)
