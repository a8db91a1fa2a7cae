"""The reference interface, its sample, and the unshaped step (the simplest reference)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass


@dataclass(slots=True)
class RefSample:
    """Reference position and its exact derivatives at one instant (SI)."""

    x_m: float = 0.0        # x1d
    v_m_s: float = 0.0      # x2d
    a_m_s2: float = 0.0     # x3d
    j_m_s3: float = 0.0     # x3d'


class Reference(ABC):
    """A reference trajectory. Subclasses fill `out` in place; `reset` rewinds any state."""

    @abstractmethod
    def sample(self, t_s: float, out: RefSample) -> None:
        """Fill `out` with x_d and its derivatives at `t_s` (once per period: no allocation)."""

    def reset(self) -> None:
        """Rewind internal state (stateless generators have none)."""


class RawStep(Reference):
    """An unshaped step: x0 before t0, x1 from t0 on; the derivatives are zero (the jump's
    impulse is not passed on: the controller sees a position error, as on the test bed)."""

    def __init__(self, x0_m: float, x1_m: float, t0_s: float) -> None:
        self.x0_m, self.x1_m, self.t0_s = x0_m, x1_m, t0_s

    def sample(self, t_s: float, out: RefSample) -> None:
        out.x_m = self.x1_m if t_s >= self.t0_s else self.x0_m
        out.v_m_s = out.a_m_s2 = out.j_m_s3 = 0.0
