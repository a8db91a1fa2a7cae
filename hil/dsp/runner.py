"""The virtual DSP's firmware on its wall clock: the device core (rtctl.hil.plant.device) with the
plant, the frame schedule and the answers to requests (`DspCore`), and its real-time loop (`run`).

The loop runs on absolute deadlines of time.monotonic at the loop rate: it drains the
link, applies the last valid command (zero-order hold), steps the plant one period, and
sends FEEDBACK every 1/feedback-rate and HEARTBEAT every 1/heartbeat-rate.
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
from rtctl.hil.plant.disturbance import Disturbance
from rtctl.hil.plant.encoder import Encoder
from rtctl.hil.plant.hydraulics import Plant
from rtctl.core.params import DisturbanceParams, EncoderParams, HydraulicParams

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
    x0_m: float = 0.0


class DspCore(DeviceCore):
    """The device core with a plant on a clock that is passed in, and its frame schedule.

    `send(cmd_id, payload)` transmits; `receive()` takes valid frames, `tick(now_s)`
    advances the plant to `now_s` and sends what is due.
    """

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, settings: DspSettings,
                 send: Callable[[int, bytes], None], *, disturbance: DisturbanceParams | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        s = settings
        if not (s.loop_rate_hz > 0 and 0 < s.feedback_rate_hz <= s.loop_rate_hz
                and 0 < s.heartbeat_rate_hz <= s.loop_rate_hz and s.watchdog_s > 0):
            raise ValueError("rates must be > 0 and at most the loop rate; watchdog must be > 0")
        super().__init__(plant, encoder, safe_current_a=s.safe_current_a, watchdog_s=s.watchdog_s,
                         on_state=self._report_state)
        self.settings = s
        self.params = plant
        self.encoder_params = encoder
        self.period_s = 1.0 / s.loop_rate_hz
        self._fb_div = max(1, round(s.loop_rate_hz / s.feedback_rate_hz))
        self._hb_div = max(1, round(s.loop_rate_hz / s.heartbeat_rate_hz))
        self.plant = Plant(plant, s.x0_m)
        self.encoder = Encoder(encoder)
        self.disturbance = Disturbance(disturbance or DisturbanceParams(), self.period_s)
        self.send = send
        self.on_event = on_event or (lambda line: None)
        self.overruns = 0
        self.plant_steps = 0        # plant periods integrated since start()
        self._t0 = 0.0
        self._sample_step = 0
        self._sample_x = s.x0_m
        self._next_fb = 0
        self._next_hb = 0

    @property
    def uptime_s(self) -> float:
        return self.plant_steps * self.period_s

    def start(self, now_s: float) -> None:
        self._t0 = now_s
        self.plant_steps = 0
        self._next_fb = 1          # the first tick sends both
        self._next_hb = 1
        self.on_event(f"event=start t_mono={now_s:.6f}")

    def _report_state(self, state: int, reason: str, now_s: float) -> None:
        self.on_event(f"event=state state={protocol.STATE_NAMES[state]} reason={reason} "
                      f"t_mono={now_s:.6f} last_cmd_mono={self.last_cmd_s:.6f} "
                      f"current_a={self.current_a:.6g} faults={self.faults}")

    # -- receive ------------------------------------------------------------------------
    def receive(self, cmd_id: int, payload: bytes, now_s: float) -> None:
        """One valid frame addressed to this node."""
        self.rx_ok += 1
        if cmd_id == protocol.CMD_COMMAND:
            w = int.from_bytes(payload, "little")
            self.command(_C_SEQ.raw(w), _C_EN.raw(w) == 1, _C_CUR.value(w), now_s)
        elif cmd_id == protocol.CMD_VERSION_REQUEST:
            self.send(protocol.CMD_FW_VERSION, protocol.FW_VERSION.encode(
                protocol=protocol.PROTOCOL_VERSION, fw_major=FW_VERSION[0], fw_minor=FW_VERSION[1],
                fw_patch=FW_VERSION[2], uptime=round(self.uptime_s, 3) % 4294967.0))
        elif cmd_id == protocol.CMD_PARAM_READ:
            pid = protocol.PARAM_READ.decode(payload)["param_id"]
            self.send(protocol.CMD_PARAM_VALUE, protocol.PARAM_VALUE.encode(
                param_id=pid, value=self.param(int(pid))))
        # DSP-to-host messages from another DSP on the link are ignored.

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
        }.get(pid, math.nan)

    # -- tick ---------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Watchdog, then integrate the plant up to now_s, then send what is due."""
        self.check_watchdog(now_s)
        self._integrate(self._due_steps(now_s))
        self.set_end_stop(self.plant.at_end_stop)
        if self.plant_steps >= self._next_fb:
            self._next_fb = max(self._next_fb + self._fb_div, self.plant_steps)
            self._send_feedback()
        if self.plant_steps >= self._next_hb:
            self._next_hb = max(self._next_hb + self._hb_div, self.plant_steps)
            self.send_heartbeat()

    def _due_steps(self, now_s: float) -> int:
        """Plant periods to integrate to reach now_s; a late wake-up counts as an overrun."""
        target = math.floor((now_s - self._t0) / self.period_s + 1e-6) + 1
        steps = target - self.plant_steps
        if steps > MAX_CATCH_UP:
            self.overruns += 1
            self.plant_steps = target - MAX_CATCH_UP
            steps = MAX_CATCH_UP
        elif steps > 1:
            self.overruns += 1
        return steps

    def _integrate(self, steps: int) -> None:
        dt = self.period_s
        plant = self.plant
        for i in range(steps):
            if i == steps - 1:  # the state at the last tick time <= now_s is what the encoder reads
                self._sample_step = self.plant_steps
                self._sample_x = plant.x_m
            force = self.disturbance.force_n(self.plant_steps * dt)
            plant.step(self.current_a, force, dt)
            self.plant_steps += 1

    def _send_feedback(self) -> None:
        counts = self.encoder.sample_counts(self._sample_x)
        # The timestamp is the plant time of the sample, not the wall time of the tick: the host
        # integrates its observers over these intervals, so they must be the plant's.
        if self.feedback(counts, self._sample_step * self.period_s) != NO_FRAME:
            self.send(protocol.CMD_FEEDBACK, self.feedback_word().to_bytes(protocol.FEEDBACK.length, "little"))

    def send_heartbeat(self) -> None:
        self.send(protocol.CMD_HEARTBEAT, self.heartbeat_word().to_bytes(protocol.HEARTBEAT.length, "little"))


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
