"""Host-side fault injection for HIL runs: a controller that goes wrong at a given device time.

The device-side faults (rtctl.hil.plant.faults) spoil what the device sends or does; two
failures of the host's own law cannot be made there: a sign error in the controller's output
(a wrong wiring convention, a sign slip in a retune) and a diverging observer (a corrupted
model coefficient). `inject_host_faults` wraps the controller so that, from the spec's start
on (the device time the driver reports), it

* sign-error: returns the negated current,
* observer-divergence: runs its observer with the input gain k_u of the opposite sign, so that
  the estimate leaves the measurement as soon as the law acts on it (SMCs only; a controller
  without an observer is refused).

The specs are the same `FAULT@SECONDS[:DURATION]` as the device's (`rtctl hil --inject`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from rtctl.controllers.base import Controller
from rtctl.hil.plant import faults as F
from rtctl.hil.plant.faults import FaultSpec
from rtctl.reference import RefSample

__all__ = ["HostFaulted", "inject_host_faults"]


class HostFaulted(Controller):
    """`inner` with the host-side faults of `specs` acting on the device time `now_s()`."""

    def __init__(self, inner: Controller, specs: Sequence[FaultSpec], now_s: Callable[[], float]) -> None:
        self.inner = inner
        self.name = inner.name            # type: ignore[misc]
        self.term_names = inner.term_names  # type: ignore[misc]
        self.specs = tuple(specs)
        self.now_s = now_s
        self._k_u = self._observer_gain()

    def _observer_gain(self) -> float:
        if not any(s.bit == F.OBSERVER_DIVERGENCE for s in self.specs):
            return math.nan
        obs = getattr(self.inner, "obs", None)
        if obs is None:
            raise ValueError(f"observer-divergence: controller {self.inner.name} has no state observer")
        from rtctl.controllers.observers import OBS_K_U
        return float(obs.coeffs[OBS_K_U])

    def _active(self, bit: int) -> bool:
        t = self.now_s()
        return any(s.bit == bit and s.start_s <= t < s.start_s + s.duration_s for s in self.specs)

    def reset(self, ref: RefSample, y_m: float, u_a: float) -> None:
        self.inner.reset(ref, y_m, u_a)

    def restart(self, ref: RefSample, y_m: float, null_current_a: float) -> None:
        self.inner.restart(ref, y_m, null_current_a)

    def update(self, ref: RefSample, y_m: float, u_last_a: float, dt_s: float) -> float:
        if self._k_u == self._k_u:
            from rtctl.controllers.observers import OBS_K_U
            sign = -1.0 if self._active(F.OBSERVER_DIVERGENCE) else 1.0
            self.inner.obs.coeffs[OBS_K_U] = sign * self._k_u   # type: ignore[attr-defined]
        u = self.inner.update(ref, y_m, u_last_a, dt_s)
        return -u if self._active(F.SIGN_ERROR) else u

    def terms(self) -> tuple[float, ...]:
        return self.inner.terms()

    def innovation_m(self) -> float | None:
        return self.inner.innovation_m()


def inject_host_faults(ctl: Controller, specs: Sequence[FaultSpec], now_s: Callable[[], float]) -> Controller:
    """`ctl` itself when no spec is a host-side fault, else wrapped (ValueError if it cannot apply)."""
    host = [s for s in specs if s.bit & F.HOST_FAULTS]
    return HostFaulted(ctl, host, now_s) if host else ctl
