"""A conformance session: the device's frames parsed as they arrive, its parameters, and
the host's commands (sent once a device period, as a control loop sends them).

Times that a rule judges are read on the device's own clock (FEEDBACK.time, 10 us steps),
so a loaded host does not make a device look late. What the host's own timing can spoil,
it detects: a command gap beyond half the device's watchdog time makes the rule
inconclusive rather than failed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from rtctl.drivers.wire import protocol

TIME_QUANTUM_S = protocol.FEEDBACK.field("time").scale       # 10 us
_TIME_WRAP_S = (protocol.FEEDBACK.field("time").mask + 1) * TIME_QUANTUM_S


class Inconclusive(Exception):
    """The host could not run the rule as designed (it stalled); no verdict on the device."""


@dataclass(slots=True)
class Fb:
    """One FEEDBACK: host arrival, device time (unwrapped), counts, seq, cmd_seq, faults."""

    t_host_s: float
    t_dev_s: float
    counts: int
    seq: int
    cmd_seq: int
    faults: int


@dataclass(slots=True)
class Hb:
    t_host_s: float
    state: int
    lock: int
    faults: int
    rx_ok: int
    rx_errors: int
    watchdog_trips: int


@dataclass
class Session:
    """The link, the frames parsed so far and the host's command sequence number."""

    link: object
    answer_timeout_s: float = 1.0
    fb: list[Fb] = field(default_factory=list)
    hb: list[Hb] = field(default_factory=list)
    answers: list[tuple[int, dict]] = field(default_factory=list)
    seq: int = 0
    params: dict[int, float] = field(default_factory=dict)
    max_gap_s: float = 0.0
    _parsed: int = 0
    _t_dev: float = math.nan
    _raw_prev: float = math.nan

    # -- receiving ----------------------------------------------------------------------
    def pump(self) -> None:
        self.link.pump()
        frames = self.link.frames
        for f in frames[self._parsed:]:
            self._parse(f)
        self._parsed = len(frames)

    def _parse(self, f) -> None:
        if f.cmd_id == protocol.CMD_FEEDBACK:
            d = protocol.FEEDBACK.decode(f.payload)
            raw = float(d["time"])
            if math.isnan(self._t_dev):
                self._t_dev = raw
            else:
                self._t_dev += (raw - self._raw_prev) % _TIME_WRAP_S
            self._raw_prev = raw
            self.fb.append(Fb(f.t_s, self._t_dev, int(d["position"]), int(d["seq"]), int(d["cmd_seq"]),
                              int(d["faults"])))
        elif f.cmd_id == protocol.CMD_HEARTBEAT:
            d = protocol.HEARTBEAT.decode(f.payload)
            self.hb.append(Hb(f.t_s, *(int(d[k]) for k in ("state", "lock", "faults", "rx_ok", "rx_errors",
                                                             "watchdog_trips"))))
        else:
            self.answers.append((f.cmd_id, protocol.message(f.cmd_id).decode(f.payload)))

    def wait(self, pred, timeout_s: float) -> bool:
        """Pump until pred() holds or timeout_s passes."""
        end = time.monotonic() + timeout_s
        while True:
            self.pump()
            if pred():
                return True
            if time.monotonic() > end:
                return False
            time.sleep(0.0005)

    def listen(self, duration_s: float) -> None:
        self.wait(lambda: False, duration_s)

    # -- requests -----------------------------------------------------------------------
    def ask(self, cmd_id: int, payload: bytes, answer_id: int, match=lambda a: True) -> dict | None:
        """Send a request; the first answer of `answer_id` that `match`es (None: no answer in time)."""
        start = len(self.answers)
        self.link.send(cmd_id, payload)
        got: list[dict] = []

        def found() -> bool:
            got.extend(a for i, a in self.answers[start:] if i == answer_id and match(a))
            return bool(got)
        return got[0] if self.wait(found, self.answer_timeout_s) else None

    def param(self, pid: int) -> float | None:
        a = self.ask(protocol.CMD_PARAM_READ, protocol.PARAM_READ.encode(param_id=pid), protocol.CMD_PARAM_VALUE,
                     lambda a: a["param_id"] == pid)
        return None if a is None else float(a["value"])

    # -- commanding ---------------------------------------------------------------------
    def payload(self, enable: bool, current_a: float, *, new_seq: bool = True) -> bytes:
        if new_seq:
            self.seq = (self.seq + 1) & 0xFF
        return protocol.COMMAND.encode(seq=self.seq, enable=int(enable), current=current_a)

    def command(self, enable: bool, current_a: float = 0.0, *, new_seq: bool = True) -> None:
        self.link.send(protocol.CMD_COMMAND, self.payload(enable, current_a, new_seq=new_seq))

    @property
    def period_s(self) -> float:
        return 1.0 / self.params[protocol.PARAM_LOOP_RATE_HZ]

    def drive(self, duration_s: float, current_a: float = 0.0, *, enable: bool = True, new_seq: bool = True,
              until=None) -> bool:
        """Send a command once a device period for duration_s (or until `until()`); True if
        `until` held. Inconclusive when the host left a gap of half the watchdog time."""
        period = self.period_s
        budget = 0.5 * self.params[protocol.PARAM_WATCHDOG_S]
        t = time.monotonic()
        end = t + duration_s
        last = t
        while t < end:
            self.command(enable, current_a, new_seq=new_seq)
            now = time.monotonic()
            self.max_gap_s = max(self.max_gap_s, now - last)
            if now - last > budget:
                raise Inconclusive(f"the host stalled {1e3 * (now - last):.0f} ms between commands "
                                   f"(half the watchdog: {1e3 * budget:.0f} ms)")
            last = now
            self.pump()
            if until is not None and until():
                return True
            t += period
            time.sleep(max(0.0, t - time.monotonic()))
        return False

    def to_idle(self) -> bool:
        """enable = 0 until a HEARTBEAT says IDLE (clears a latched fault)."""
        n = len(self.hb)
        hb_s = 1.0 / self.params[protocol.PARAM_HEARTBEAT_RATE_HZ]
        return self.drive(3 * hb_s, enable=False, until=lambda: any(h.state == protocol.STATE_IDLE
                                                                     for h in self.hb[n:]))

    def newest_fb(self) -> Fb | None:
        return self.fb[-1] if self.fb else None
