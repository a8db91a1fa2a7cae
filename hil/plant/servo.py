"""One simulated servo: the device core (rtctl.hil.plant.device), the plant, the encoder and the
water-flow force, on device time (whole periods since reset), advanced one period at a time.

`step()` is one period of the world: the device's watchdog and its safe action (outside
ENABLED, on the last sample) at the period's start, the plant
over the period at the current the device applies and the disturbance force, the device time
one period on, and the encoder's sample at the period's end (and the end-stop flag).
`feedback()` makes the last sample the frame the host is sent (the device core's injected
faults act there). Both device ends step it and neither steps the plant itself: the loopback
driver one period per command (lockstep), the virtual DSP as many periods as its wall clock
has gone on (rtctl.hil.dsp.runner).
"""

from __future__ import annotations

from rtctl.core.params import DisturbanceParams, EncoderParams, HydraulicParams
from rtctl.core.safe_action import SafeAction
from rtctl.core.units import MM
from rtctl.hil.plant import faults as F
from rtctl.hil.plant.device import DEFAULT_WATCHDOG_S, DeviceCore, StateListener
from rtctl.hil.plant.disturbance import DelayedDisturbance, Disturbance
from rtctl.hil.plant.encoder import Encoder
from rtctl.hil.plant.hydraulics import Plant


class SimulatedServo:
    """Device core, plant, encoder and disturbance, stepped by one `period_s` per `step()`."""

    __slots__ = ("device", "params", "period_s", "x0_m", "plant", "encoder", "disturbance", "steps",
                 "force_n", "sample_x_m", "sample_counts", "sample_time_s", "_stuck_a")

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, period_s: float,
                 disturbance: DisturbanceParams | None = None, x0_m: float = 0.0, *,
                 safe_current_a: float = 0.0, watchdog_s: float = DEFAULT_WATCHDOG_S,
                 on_state: StateListener | None = None, safe_action: SafeAction | None = None) -> None:
        """ValueError when x0_m lies outside the stroke or the plant cannot be stepped by period_s."""
        if not 0.0 <= x0_m <= plant.stroke_m:
            raise ValueError(f"initial position {x0_m / MM:g} mm is outside the stroke "
                             f"0..{plant.stroke_m / MM:g} mm")
        self.device = DeviceCore(plant, encoder, safe_current_a=safe_current_a, watchdog_s=watchdog_s,
                                 on_state=on_state, safe_action=safe_action)
        self.params = plant
        self.period_s = period_s
        self.x0_m = x0_m
        self.plant = Plant(plant, x0_m, period_s=period_s)
        self.encoder = Encoder(encoder)
        # replaced by the loopback's start_disturbance (a scenario's force from a given time on)
        self.disturbance: Disturbance | DelayedDisturbance = Disturbance(
            disturbance or DisturbanceParams(), period_s)
        self.reset()

    def reset(self) -> None:
        """Power-up: the piston at rest at x0_m, the device IDLE, time 0, the first sample taken."""
        self.plant.reset(self.x0_m)
        self.encoder.reset()
        self.disturbance.reset()
        self.device.reset()
        self.steps = 0
        self._stuck_a: float | None = None   # valve-stuck: the current whose spool target is where it stuck
        self.force_n = self.disturbance.force_n(0.0)    # held over the coming period
        self._sample()

    @property
    def time_s(self) -> float:
        """Device time: the start of the coming period."""
        return self.steps * self.period_s

    def step(self) -> None:
        """One period: watchdog, plant at the applied current and the force, time, sample."""
        device = self.device
        dt = self.period_s
        device.check_watchdog(self.steps * dt)
        device.safe_output(self.sample_counts, dt)
        current = device.current_a
        if device.injected & F.VALVE_STUCK:
            if self._stuck_a is None:
                self._stuck_a = self.plant.spool_current_a()
            current = self._stuck_a
        elif self._stuck_a is not None:
            self._stuck_a = None
        self.plant.step(current, self.force_n, dt)
        self.steps += 1
        self.force_n = self.disturbance.force_n(self.steps * dt)
        self._sample()

    def skip(self, periods: int) -> None:
        """Let `periods` periods pass unsimulated (a device end that fell too far behind its clock)."""
        self.steps += periods
        self.force_n = self.disturbance.force_n(self.steps * self.period_s)

    def _sample(self) -> None:
        """The encoder's reading at the end of the period (the start of the next)."""
        x = self.plant.x_m
        self.sample_x_m = x
        self.sample_counts = self.encoder.sample_counts(x)
        self.sample_time_s = self.steps * self.period_s
        self.device.set_end_stop(self.plant.at_end_stop)

    def feedback(self) -> int:
        """The frame of the last sample, into the device core's frame_* fields: NEW_FRAME,
        REPEATED_FRAME or NO_FRAME (rtctl.hil.plant.device)."""
        return self.device.feedback(self.sample_counts, self.sample_time_s)
