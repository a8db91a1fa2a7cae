"""The interface every controller implements. Pure math: no I/O, no clock."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

from rtctl.reference import RefSample


class Controller(ABC):
    """Position controller: reference + measured position -> valve current (A).

    The loop owns time: `update` runs once per new feedback sample with `dt_s` the device
    time since the previous sample (more than a period after an overrun or a late frame;
    the nominal period when that gap is implausible), and never gates on its own clock.
    """

    name: ClassVar[str]
    # Names (with units) of the internal terms exposed for logging, in the order
    # `terms()` returns them.
    term_names: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def reset(self, ref: RefSample, y_m: float, u_a: float) -> None:
        """Bumpless start from the measured position `y_m` and the current `u_a` now applied."""

    @abstractmethod
    def update(self, ref: RefSample, y_m: float, u_last_a: float, dt_s: float) -> float:
        """One cycle: returns the valve-current command in A (before the loop's limits).

        `u_last_a` is the current actually applied during the last period (after limits).
        """

    def terms(self) -> tuple[float, ...]:
        """Current values of the terms named in `term_names`."""
        return ()

    def restart(self, ref: RefSample, y_m: float, null_current_a: float) -> None:
        """Start from the measured position with no memory of the current now applied: taking
        over from a controller that ran away, whose current is the fault's. The default is a
        bumpless start from the valve's null current; a controller with an integrator
        overrides it to start that integrator empty."""
        self.reset(ref, y_m, null_current_a)

    def innovation_m(self) -> float | None:
        """The observer's output error y - x1^ after the last update (m), for the supervisor's
        runaway check; None for a controller without a state observer."""
        return None
