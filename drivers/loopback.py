"""Loopback driver: the simulated plant in the driver's slot, advanced in lockstep.

Each `write()` holds the current over one loop period and integrates the plant across
it; the next `read()` returns the encoder sample taken at the end of that period. A run
is therefore deterministic and as fast as the host computes it.
"""

from __future__ import annotations

import math

from drivers.base import FAULT_END_STOP, Driver, DriverIOError, DriverStatus, Feedback
from hil.disturbance import Disturbance
from hil.encoder import Encoder
from hil.params import DisturbanceParams, EncoderParams, HydraulicParams
from hil.plant import Plant


class LoopbackDriver(Driver):
    """The simulated water-jet servo, stepped by one `period_s` per command."""

    name = "loopback"

    def __init__(self, plant: HydraulicParams, encoder: EncoderParams, period_s: float,
                 disturbance: DisturbanceParams | None = None, x0_m: float = 0.0) -> None:
        self.params = plant
        self.period_s = period_s
        self.x0_m = x0_m
        self.plant = Plant(plant, x0_m)
        self.encoder = Encoder(encoder)
        self.disturbance = Disturbance(disturbance or DisturbanceParams(), period_s)
        self.feedback = Feedback()
        self._status = DriverStatus(name=self.name)
        self._t_s = 0.0
        self._seq = 0
        self._force_n = 0.0
        self._enabled = False
        self._x_sampled_m = x0_m
        self._truth = (x0_m, 0.0)

    def open(self) -> None:
        self.plant.reset(self.x0_m)
        self.encoder.reset()
        self.disturbance.reset()
        self._t_s = 0.0
        self._seq = 0
        self._force_n = self.disturbance.force_n(0.0)
        self._sample()
        self._status.open = True

    def _sample(self) -> None:
        fb = self.feedback
        self._x_sampled_m = self.plant.x_m
        fb.position_m = self.encoder.sample(self._x_sampled_m)
        fb.seq = self._seq
        fb.device_time_s = self._t_s
        fb.age_s = 0.0
        fb.device_faults = FAULT_END_STOP if self.plant.at_end_stop else 0
        fb.fresh = True
        self._status.frames_rx += 1

    def read(self) -> Feedback:
        if not self._status.open:
            raise DriverIOError("loopback: read on a closed driver")
        return self.feedback

    def write(self, current_a: float, enable: bool) -> None:
        if not self._status.open:
            raise DriverIOError("loopback: write on a closed driver")
        if not math.isfinite(current_a):
            raise DriverIOError(f"loopback: non-finite current command {current_a}")
        self._enabled = enable
        self._truth = (self._x_sampled_m, self._force_n)
        self.plant.step(current_a, self._force_n, self.period_s)
        self._t_s += self.period_s
        self._seq += 1
        self._force_n = self.disturbance.force_n(self._t_s)
        self._status.frames_tx += 1
        self._sample()

    def close(self) -> None:
        self._status.open = False

    def status(self) -> DriverStatus:
        return self._status

    def truth(self) -> tuple[float, float]:
        """True position (m) when the last command's feedback was sampled, and the force (N) held over its period."""
        return self._truth
