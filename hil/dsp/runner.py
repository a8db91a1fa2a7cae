"""The virtual DSP's firmware on its wall clock: the simulated servo (rtctl.hil.plant.servo) with
the frame schedule and the answers to requests (`DspCore`), and its real-time loop (`run`).

The loop runs on absolute deadlines of time.monotonic at the loop rate: it drains the
link, applies the last valid command (zero-order hold), steps the servo through the periods
the wall clock has gone on, and sends FEEDBACK every 1/feedback-rate and HEARTBEAT every
1/heartbeat-rate.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from rtctl.drivers.wire import protocol
from rtctl.hil.plant.device import DEFAULT_WATCHDOG_S, NO_FRAME, DeviceCore
from rtctl.hil.plant.servo import SimulatedServo
from rtctl.core.params import DisturbanceParams, EncoderParams, HydraulicParams
from rtctl.core.safe_action import SafeAction

FW_VERSION = (0, 1, 0)
# At most this many plant periods are integrated in one tick after a late wake-up.
MAX_CATCH_UP = 50

_C = protocol.COMMAND
_C_SEQ, _C_EN, _C_CUR = (_C.field(n) for n in ("seq", "enable", "current"))


@dataclass(frozen=True, slots=True)
class DspSettings:
    """The DSP's own configuration (its 'firmware' parameters)."""

    node_id: int = 1
    loop_rate_hz: float = 1000.0
    feedback_rate_hz: float = 1000.0
    heartbeat_rate_hz: float = 10.0
    watchdog_s: float = DEFAULT_WATCHDOG_S
    safe_current_a: float = 0.0
    safe_action: SafeAction = SafeAction()
    x0_m: float = 0.0


class DspCore:
    """The simulated servo on a clock that is passed in, and its frame schedule.

    `send(cmd_id, payload)` transmits; `receive()` takes valid frames, `tick(now_s)`
    advances the servo to `now_s` and sends what is due. The servo runs on device time
    (periods since `start()`); a frame is stamped with the device time it arrives at.
    """

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, settings: DspSettings,
                 send: Callable[[int, bytes], None], *, disturbance: DisturbanceParams | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        s = settings
        if not (s.loop_rate_hz > 0 and 0 < s.feedback_rate_hz <= s.loop_rate_hz
                and 0 < s.heartbeat_rate_hz <= s.loop_rate_hz and s.watchdog_s > 0):
            raise ValueError("rates must be > 0 and at most the loop rate; watchdog must be > 0")
        self.settings = s
        self.params = plant
        self.encoder_params = encoder
        self.period_s = 1.0 / s.loop_rate_hz
        self._fb_div = max(1, round(s.loop_rate_hz / s.feedback_rate_hz))
        self._hb_div = max(1, round(s.loop_rate_hz / s.heartbeat_rate_hz))
        self.servo = SimulatedServo(plant, encoder, self.period_s, disturbance, s.x0_m,
                                    safe_current_a=s.safe_current_a, watchdog_s=s.watchdog_s,
                                    safe_action=s.safe_action,
                                    on_state=self._report_state)
        self.device: DeviceCore = self.servo.device
        self.send = send
        self.on_event = on_event or (lambda line: None)
        self.overruns = 0
        self._t0 = 0.0
        self._next_fb = 0
        self._next_hb = 0

    @property
    def plant_steps(self) -> int:
        """Plant periods integrated (or skipped) since start()."""
        return self.servo.steps

    @property
    def uptime_s(self) -> float:
        return self.servo.time_s

    def start(self, now_s: float) -> None:
        """Power-up at wall time now_s: device time 0."""
        self._t0 = now_s
        self.servo.reset()
        self._next_fb = 1          # the first tick sends both
        self._next_hb = 1
        self.on_event(f"event=start t_mono={now_s:.6f}")

    def _report_state(self, state: int, reason: str, t_s: float) -> None:
        d = self.device
        self.on_event(f"event=state state={protocol.STATE_NAMES[state]} reason={reason} "
                      f"t_mono={self._t0 + t_s:.6f} last_cmd_mono={self._t0 + d.last_cmd_s:.6f} "
                      f"current_a={d.current_a:.6g} faults={d.faults}")

    # -- receive ------------------------------------------------------------------------
    def receive(self, cmd_id: int, payload: bytes, now_s: float) -> None:
        """One valid frame addressed to this node, arrived at wall time now_s."""
        self.device.rx_ok += 1
        if cmd_id == protocol.CMD_COMMAND:
            w = int.from_bytes(payload, "little")
            self.device.command(_C_SEQ.raw(w), _C_EN.raw(w) == 1, _C_CUR.value(w), now_s - self._t0)
        elif cmd_id == protocol.CMD_VERSION_REQUEST:
            self.send(protocol.CMD_FW_VERSION, protocol.FW_VERSION.encode(
                protocol=protocol.PROTOCOL_VERSION, fw_major=FW_VERSION[0], fw_minor=FW_VERSION[1],
                fw_patch=FW_VERSION[2], uptime=round(self.uptime_s, 3) % 4294967.0))
        elif cmd_id == protocol.CMD_PARAM_READ:
            pid = protocol.PARAM_READ.decode(payload)["param_id"]
            self.send(protocol.CMD_PARAM_VALUE, protocol.PARAM_VALUE.encode(
                param_id=pid, value=self.param(int(pid))))
        # DSP-to-host messages from another DSP on the link are ignored.

    def rx_error(self, n: int = 1) -> None:
        """n frames rejected by the link (CRC or malformed)."""
        self.device.rx_error(n)

    def param(self, pid: int) -> float:
        s = self.settings
        return {
            protocol.PARAM_ENCODER_RESOLUTION_M: self.encoder_params.resolution_m,
            protocol.PARAM_WATCHDOG_S: s.watchdog_s,
            protocol.PARAM_FEEDBACK_RATE_HZ: s.loop_rate_hz / self._fb_div,
            protocol.PARAM_HEARTBEAT_RATE_HZ: s.loop_rate_hz / self._hb_div,
            protocol.PARAM_SAFE_CURRENT_A: s.safe_current_a,
            protocol.PARAM_RATED_CURRENT_A: self.params.rated_current_a,
            protocol.PARAM_LOOP_RATE_HZ: s.loop_rate_hz,
            protocol.PARAM_STROKE_M: self.params.stroke_m,
            protocol.PARAM_NODE_ID: float(s.node_id),
            protocol.PARAM_SAFE_ACTION: float(s.safe_action.action),
            protocol.PARAM_HOLD_GAIN_A_PER_M: s.safe_action.gain_a_per_m,
            protocol.PARAM_HOLD_INTEGRAL_A_PER_M_S: s.safe_action.integral_a_per_m_s,
            protocol.PARAM_HOLD_LIMIT_A: s.safe_action.limit_a,
            protocol.PARAM_CENTER_RATE_M_S: s.safe_action.center_rate_m_s,
        }.get(pid, math.nan)

    # -- tick ---------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Step the servo through the periods up to the one now_s falls in, and send what is due.

        That last period is stepped now, at the newest command's current (zero-order hold
        from the period's start); the FEEDBACK sent is the sample at its start, the last
        period boundary before now_s, taken before it is stepped."""
        steps = self._due_steps(now_s)
        if steps <= 0:
            return
        servo = self.servo
        for _ in range(steps - 1):
            servo.step()
        end = servo.steps + 1
        if end >= self._next_fb:
            self._next_fb = max(self._next_fb + self._fb_div, end)
            if servo.feedback() != NO_FRAME:
                self.send(protocol.CMD_FEEDBACK,
                          self.device.feedback_word().to_bytes(protocol.FEEDBACK.length, "little"))
        servo.step()
        if end >= self._next_hb:
            self._next_hb = max(self._next_hb + self._hb_div, end)
            self.send_heartbeat()

    def _due_steps(self, now_s: float) -> int:
        """Plant periods to step to reach now_s; a late wake-up counts as an overrun."""
        target = math.floor((now_s - self._t0) / self.period_s + 1e-6) + 1
        steps = target - self.servo.steps
        if steps > MAX_CATCH_UP:
            self.overruns += 1
            self.servo.skip(steps - MAX_CATCH_UP)
            steps = MAX_CATCH_UP
        elif steps > 1:
            self.overruns += 1
        return steps

    def send_heartbeat(self) -> None:
        self.send(protocol.CMD_HEARTBEAT,
                  self.device.heartbeat_word().to_bytes(protocol.HEARTBEAT.length, "little"))


class Link(Protocol):
    """What the loop needs of a link (rtctl.hil.dsp.links, rtctl.hil.dsp.faults)."""

    kind: str
    path: str

    def poll(self, core: DspCore, now_s: float) -> None: ...
    def send(self, cmd_id: int, payload: bytes) -> None: ...
    def close(self) -> None: ...


def run(core: DspCore, link: Link, stop: threading.Event, duration_s: float | None = None) -> None:
    """The real-time loop on absolute deadlines; skip-ahead (no burst) after an overrun."""
    core.send = link.send
    period = core.period_s
    clock = time.monotonic
    t0 = clock()
    core.start(t0)
    end = math.inf if duration_s is None else t0 + duration_s
    deadline = t0
    while not stop.is_set():
        now = clock()
        if now >= end:
            break
        link.poll(core, now)
        core.tick(now)
        deadline += period
        now = clock()
        if now > deadline:
            deadline += math.ceil((now - deadline) / period) * period   # skip ahead
        delay = deadline - now
        if delay > 0:
            time.sleep(delay)
