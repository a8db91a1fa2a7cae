"""The protocol's rules (docs/protocol.md), each checked on a live device by what it sends
back. docs/conformance.md gives each rule, what is sent, and the bound with its basis.

Every rule starts from IDLE and leaves the device IDLE. Bounds are in the device's own
terms: its loop period T (parameter 7), feedback period T_fb (1/parameter 3), watchdog W
(parameter 2), and the 10 us quantum of FEEDBACK.time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from rtctl.conformance.session import TIME_QUANTUM_S, Inconclusive, Session
from rtctl.drivers.wire import protocol as P

KNOWN_BITS = P.FAULT_WATCHDOG | P.FAULT_END_STOP | P.FAULT_SENSOR | P.FAULT_OVERCURRENT


@dataclass(frozen=True, slots=True)
class Rig:
    """What the host knows of the rig from its config (SI)."""

    resolution_m: float
    velocity_gain_m_s_per_a: float   # K_v: piston speed per ampere
    spool_time_constant_s: float
    hold_gain_a_per_m: float
    hold_integral_a_per_m_s: float
    hold_limit_a: float


@dataclass(frozen=True, slots=True)
class Result:
    rule: str
    status: str      # pass, fail, n/a, inconclusive
    detail: str


class Fail(Exception):
    """A rule broken; the message says how."""


class NotApplicable(Exception):
    """The rule does not apply to this link or device."""


def _p(s: Session, pid: int) -> float:
    return s.params[pid]


def _hb_s(s: Session) -> float:
    return 1.0 / _p(s, P.PARAM_HEARTBEAT_RATE_HZ)


def _fb_s(s: Session) -> float:
    return 1.0 / _p(s, P.PARAM_FEEDBACK_RATE_HZ)


def check_version(s: Session, rig: Rig) -> str:
    a = s.ask(P.CMD_VERSION_REQUEST, b"", P.CMD_FW_VERSION)
    if a is None:
        raise Fail(f"no FW_VERSION within {s.answer_timeout_s:g} s of VERSION_REQUEST")
    if a["protocol"] != P.PROTOCOL_VERSION:
        raise Fail(f"protocol {a['protocol']}, not {P.PROTOCOL_VERSION}")
    return f"protocol {a['protocol']}, firmware {a['fw_major']}.{a['fw_minor']}.{a['fw_patch']}"


def check_parameters(s: Session, rig: Rig) -> str:
    """Every documented parameter answered, plausible and as the config expects. (Read once
    at the start: the other rules' bounds use them.)"""
    missing = [pid for pid in P.PARAM_NAMES if pid not in s.params]
    if missing:
        raise Fail(f"no answer for parameter(s) {missing}")
    loop = _p(s, P.PARAM_LOOP_RATE_HZ)
    if not (0 < _p(s, P.PARAM_FEEDBACK_RATE_HZ) <= loop and 0 < _p(s, P.PARAM_HEARTBEAT_RATE_HZ) <= loop
            and _p(s, P.PARAM_WATCHDOG_S) > 0 and _p(s, P.PARAM_RATED_CURRENT_A) > 0):
        raise Fail("rates, watchdog or rated current out of range")
    f32 = 2.0 ** -23 * 4      # float32 on the wire: a few ulps
    expect = {P.PARAM_ENCODER_RESOLUTION_M: rig.resolution_m, P.PARAM_HOLD_GAIN_A_PER_M: rig.hold_gain_a_per_m,
              P.PARAM_HOLD_INTEGRAL_A_PER_M_S: rig.hold_integral_a_per_m_s, P.PARAM_HOLD_LIMIT_A: rig.hold_limit_a}
    for pid, want in expect.items():
        if not math.isclose(_p(s, pid), want, rel_tol=f32, abs_tol=1e-12):
            raise Fail(f"{P.PARAM_NAMES[pid]} = {_p(s, pid):.6g}, the config's is {want:.6g}")
    return f"{len(P.PARAM_NAMES)} parameters answered, as the config expects"


def check_framing(s: Session, rig: Rig) -> str:
    """For a second, every frame decodes and FEEDBACK comes once a feedback period on the
    device's clock (median spacing T_fb within one time quantum)."""
    n0, r0 = len(s.fb), s.link.rejected
    s.listen(1.0)
    rejected = s.link.rejected - r0
    if rejected:
        raise Fail(f"{rejected} frames from the device rejected ({s.link.last_error})")
    fb = s.fb[n0:]
    gaps = sorted(b.t_dev_s - a.t_dev_s for a, b in zip(fb, fb[1:]) if (b.seq - a.seq) % 256 == 1)
    if len(gaps) < 2:
        raise Fail(f"{len(fb)} FEEDBACK frames in 1 s")
    median = gaps[len(gaps) // 2]
    if abs(median - _fb_s(s)) > TIME_QUANTUM_S * 1.5:
        raise Fail(f"FEEDBACK every {median * 1e3:.3f} ms of device time, parameter 3 says {_fb_s(s) * 1e3:.3f} ms")
    return f"{len(fb)} FEEDBACK in 1 s, every {median * 1e3:.3f} ms of device time; 0 rejected"


def _rejects(s: Session, send: list[Callable[[], None]], what: str) -> str:
    """Each `send` while IDLE: ignored (no ENABLED, cmd_seq not echoed), counted in rx_errors."""
    s.to_idle()
    before = s.hb[-1]
    for f in send:
        f()
    n = len(s.hb)
    s.listen(3 * _hb_s(s))      # one heartbeat to be due after the frames, one to arrive, one spare
    after = s.hb[n:]
    if not after:
        raise Fail("no HEARTBEAT")
    if any(h.state == P.STATE_ENABLED for h in after) or any(b.cmd_seq == s.seq for b in s.fb[-50:]):
        raise Fail(f"a COMMAND with {what} was applied")
    counted = (after[-1].rx_errors - before.rx_errors) % 65536
    if counted != len(send):
        raise Fail(f"{len(send)} frame(s) with {what}: rx_errors went up by {counted}")
    return f"{len(send)} frame(s) with {what} ignored and counted"


def check_crc(s: Session, rig: Rig) -> str:
    if not s.link.checks_crc:
        raise NotApplicable("on CAN the controller checks the CRC")
    return _rejects(s, [lambda: s.link.send_bad_crc(P.CMD_COMMAND, s.payload(True, 0.0))], "a bad CRC")


def check_malformed(s: Session, rig: Rig) -> str:
    def reserved() -> None:
        w = int.from_bytes(s.payload(True, 0.0), "little") | 1 << 9
        s.link.send_unchecked(P.CMD_COMMAND, w.to_bytes(P.COMMAND.length, "little"))
    return _rejects(s, [reserved, lambda: s.link.send_unchecked(P.CMD_COMMAND, s.payload(True, 0.0)[:5])],
                    "reserved bits set or a wrong length")


def _trip_delay(s: Session, n0: int, seq: int) -> float | None:
    """Device time from the first FEEDBACK echoing `seq` to the first with FAULT_WATCHDOG."""
    fb = s.fb[n0:]
    echo = next((b for b in fb if b.cmd_seq == seq), None)
    trip = next((b for b in fb if b.faults & P.FAULT_WATCHDOG), None)
    return None if echo is None or trip is None else trip.t_dev_s - echo.t_dev_s


def _trip_bounds(s: Session) -> tuple[float, float]:
    """A trip W after the last command, seen on the feedback: no earlier than W less one
    feedback period (the frames' granularity), no later than W + 2 T (the check at the start
    of the next period, shown by the frame after it) + T_fb, each +- one time quantum."""
    w, t, tfb = _p(s, P.PARAM_WATCHDOG_S), s.period_s, _fb_s(s)
    return w - tfb - TIME_QUANTUM_S, w + 2 * t + tfb + TIME_QUANTUM_S


def _expect_trip(s: Session, n0: int, seq: int, what: str) -> str:
    lo, hi = _trip_bounds(s)
    dt = _trip_delay(s, n0, seq)
    if dt is None:
        raise Fail(f"{what}: no watchdog trip within {3 * _p(s, P.PARAM_WATCHDOG_S) * 1e3:.0f} ms")
    if not lo <= dt <= hi:
        raise Fail(f"{what}: tripped {dt * 1e3:.2f} ms after the last command (allowed {lo * 1e3:.2f}-"
                   f"{hi * 1e3:.2f} ms for a {_p(s, P.PARAM_WATCHDOG_S) * 1e3:g} ms watchdog)")
    return f"{dt * 1e3:.2f} ms (allowed {lo * 1e3:.2f}-{hi * 1e3:.2f})"


def check_sequence(s: Session, rig: Rig) -> str:
    """cmd_seq echoes the last COMMAND applied; a repeated seq does not feed the watchdog."""
    s.to_idle()
    n0 = len(s.fb)
    s.drive(0.1)
    last = s.seq
    if not s.wait(lambda: s.fb[-1].cmd_seq == last, s.answer_timeout_s):
        raise Fail(f"cmd_seq {s.fb[-1].cmd_seq} {s.answer_timeout_s:g} s after seq {last} was sent")
    s.drive(3 * _p(s, P.PARAM_WATCHDOG_S), new_seq=False, until=lambda: s.fb[-1].faults & P.FAULT_WATCHDOG)
    detail = _expect_trip(s, n0, last, "the same seq repeated")
    s.to_idle()
    return f"echoed; a repeated seq tripped the watchdog in {detail}"


def check_watchdog(s: Session, rig: Rig) -> str:
    s.to_idle()
    trips0 = s.hb[-1].watchdog_trips
    n0 = len(s.fb)
    s.drive(0.1)
    n1 = len(s.fb)
    w = _p(s, P.PARAM_WATCHDOG_S)
    s.wait(lambda: any(b.faults & P.FAULT_WATCHDOG for b in s.fb[n1:]), 3 * w)
    detail = _expect_trip(s, n0, s.seq, "commands stopped")
    n = len(s.hb)
    s.listen(3 * _hb_s(s))
    h = s.hb[-1] if len(s.hb) > n else None
    if h is None or h.state != P.STATE_SAFE_FAULT or (h.watchdog_trips - trips0) % 65536 != 1:
        raise Fail("after the trip the HEARTBEAT does not say SAFE_FAULT with watchdog_trips + 1")
    s.to_idle()
    return f"tripped {detail}; SAFE_FAULT, watchdog_trips + 1"


def check_latch(s: Session, rig: Rig) -> str:
    """After a trip, enable = 1 stays SAFE_FAULT; enable = 0 clears it; then enable = 1 enables."""
    s.to_idle()
    s.drive(0.1)
    n1 = len(s.fb)
    if not s.wait(lambda: any(b.faults & P.FAULT_WATCHDOG for b in s.fb[n1:]), 3 * _p(s, P.PARAM_WATCHDOG_S)):
        raise Fail("no watchdog trip to latch")
    n = len(s.hb)
    s.drive(3 * _hb_s(s), enable=True)
    if any(h.state != P.STATE_SAFE_FAULT for h in s.hb[n:]) or not s.fb[-1].faults & P.FAULT_WATCHDOG:
        raise Fail("enable = 1 after a watchdog trip left SAFE_FAULT without an enable edge")
    if not s.to_idle() or s.drive(3 * _fb_s(s), enable=False) or s.fb[-1].faults & P.FAULT_WATCHDOG:
        raise Fail("enable = 0 did not clear the latched watchdog fault")
    n = len(s.hb)
    if not s.drive(3 * _hb_s(s), until=lambda: any(h.state == P.STATE_ENABLED for h in s.hb[n:])):
        raise Fail("enable = 1 after the clearing enable = 0 did not enable")
    s.to_idle()
    return "enable = 1 held in SAFE_FAULT; enable = 0 -> IDLE, cleared; enable = 1 -> ENABLED"


def _toward_mid(s: Session) -> float:
    """+1 or -1: the direction (in counts) from the piston's reading to mid-stroke."""
    mid = 0.5 * _p(s, P.PARAM_STROKE_M) / _p(s, P.PARAM_ENCODER_RESOLUTION_M)
    return 1.0 if s.fb[-1].counts < mid else -1.0


def check_fault_bits(s: Session, rig: Rig) -> str:
    """A current a quarter above the rating is flagged FAULT_OVERCURRENT (and clamped) while
    commanded, cleared by an in-range command; no undefined bit is ever set. The over-rated
    current lasts three feedback periods: at the rated speed that is under a millimetre."""
    s.to_idle()
    rated = _p(s, P.PARAM_RATED_CURRENT_A)
    n = len(s.fb)
    s.drive(3 * _fb_s(s) + 2 * s.period_s, 1.25 * rated * _toward_mid(s))
    flagged = any(b.faults & P.FAULT_OVERCURRENT for b in s.fb[n:])
    n = len(s.fb)
    s.drive(3 * _fb_s(s) + 2 * s.period_s, 0.0)
    cleared = not s.fb[-1].faults & P.FAULT_OVERCURRENT
    s.to_idle()
    unknown = {b.faults & ~KNOWN_BITS for b in s.fb} | {h.faults & ~KNOWN_BITS for h in s.hb}
    if not flagged:
        raise Fail(f"{1.25 * rated * 1e3:g} mA commanded (rated {rated * 1e3:g}): no FAULT_OVERCURRENT")
    if not cleared:
        raise Fail("FAULT_OVERCURRENT still set after an in-range command")
    if unknown - {0}:
        raise Fail(f"undefined fault bits set: {sorted(unknown - {0})}")
    return "overcurrent flagged and cleared; no undefined bits"


def check_heartbeat(s: Session, rig: Rig) -> str:
    """HEARTBEAT at parameter 4 over a second (+-1 frame at each end of the window), and in
    every one so far the lock output asserted exactly when the state is not ENABLED."""
    n = len(s.hb)
    s.listen(1.0)
    count, want = len(s.hb) - n, _p(s, P.PARAM_HEARTBEAT_RATE_HZ)
    if abs(count - want) > 2:
        raise Fail(f"{count} HEARTBEAT in 1 s, parameter 4 says {want:g} Hz")
    wrong = [h for h in s.hb if h.lock != (h.state != P.STATE_ENABLED)]
    if wrong:
        raise Fail(f"{len(wrong)} of {len(s.hb)} HEARTBEAT with lock = {wrong[0].lock} in "
                   f"{P.STATE_NAMES.get(wrong[0].state, wrong[0].state)}")
    return f"{count} in 1 s; lock asserted outside ENABLED in all {len(s.hb)}"


def check_safe_action(s: Session, rig: Rig) -> str:
    """Moving at v0 (a fifth of the hold clamp: a speed the hold itself may use), then
    enable = 0: with `hold` the piston stays within d = v0 (2 T + 3 tau) + 2 counts of the
    reading it went safe at, for the hold's settling time 5 / omega_n (omega_n^2 = K_v k_i);
    2 T: the device acts on the next period's reading; 3 tau: the spool's first-order lag to
    95 %. A device holding any other target drifts away from it."""
    action = int(_p(s, P.PARAM_SAFE_ACTION))
    if action == 0:
        raise NotApplicable("zero-current: the device promises no position")
    s.to_idle()
    res = _p(s, P.PARAM_ENCODER_RESOLUTION_M)
    i_m = 0.2 * _p(s, P.PARAM_HOLD_LIMIT_A) * _toward_mid(s)
    s.drive(0.25, i_m)
    last = s.seq
    v0 = abs(i_m) * rig.velocity_gain_m_s_per_a
    wn = math.sqrt(rig.velocity_gain_m_s_per_a * _p(s, P.PARAM_HOLD_INTEGRAL_A_PER_M_S))
    n = len(s.fb)
    s.drive(5.0 / wn, enable=False)
    fb = s.fb[n:]
    entry = next((b for b in fb if b.cmd_seq == (last + 1) & 0xFF), None)
    if entry is None:
        raise Inconclusive("no FEEDBACK echoing the disable")
    bound = v0 * (2 * s.period_s + 3 * rig.spool_time_constant_s) + 2 * res
    if action == 2:   # center: towards mid-stroke, no faster than the slew (parameter 14) allows
        return _check_center(s, fb, entry, bound)
    worst = max(abs(b.counts - entry.counts) for b in fb[fb.index(entry):]) * res
    if worst > bound:
        raise Fail(f"hold: the piston moved {worst * 1e3:.3f} mm from where it went safe (bound "
                   f"{bound * 1e3:.3f} mm at {v0 * 1e3:.1f} mm/s)")
    return f"hold: within {worst * 1e3:.3f} mm of the entry reading (bound {bound * 1e3:.3f} mm)"


def _check_center(s: Session, fb, entry, bound: float) -> str:
    res = _p(s, P.PARAM_ENCODER_RESOLUTION_M)
    mid = 0.5 * _p(s, P.PARAM_STROKE_M)
    x0, x1 = entry.counts * res, fb[-1].counts * res
    dt = fb[-1].t_dev_s - entry.t_dev_s
    allowed = _p(s, P.PARAM_CENTER_RATE_M_S) * dt + bound
    if abs(x1 - mid) > abs(x0 - mid) + bound or abs(x1 - x0) > allowed:
        raise Fail(f"center: {x0 * 1e3:.3f} -> {x1 * 1e3:.3f} mm in {dt:.2f} s (mid {mid * 1e3:g} mm)")
    return f"center: {x0 * 1e3:.3f} -> {x1 * 1e3:.3f} mm toward mid-stroke in {dt:.2f} s"


RULES: dict[str, Callable[[Session, Rig], str]] = {
    "version": check_version, "parameters": check_parameters, "framing": check_framing,
    "crc": check_crc, "malformed": check_malformed, "sequence": check_sequence,
    "watchdog": check_watchdog, "latch": check_latch, "fault-bits": check_fault_bits,
    "heartbeat": check_heartbeat, "safe-action": check_safe_action,
}


def run_rule(name: str, s: Session, rig: Rig) -> Result:
    """One rule's verdict (its exceptions turned into a status)."""
    try:
        return Result(name, "pass", RULES[name](s, rig))
    except Fail as exc:
        status, detail = "fail", str(exc)
    except NotApplicable as exc:
        status, detail = "n/a", str(exc)
    except Inconclusive as exc:
        status, detail = "inconclusive", str(exc)
    try:
        s.to_idle()
    except Inconclusive:
        pass
    return Result(name, status, detail)
