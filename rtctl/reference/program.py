"""What the daemon tracks: a min-snap move from where the reference is, then a hold or a scenario."""

from __future__ import annotations

from rtctl.reference import MinSnapStep, Reference, RefSample, min_snap_duration_s


class ReferenceProgram(Reference):
    """What the daemon tracks: a min-snap move, then a hold or a scenario's reference.

    When the loop commits the program (`begin`), it moves from where the reference is
    to `target_m` at a peak speed of `speed_m_s` (a program without a target holds
    where it starts), then either holds the target or plays `then`, a scenario's
    reference on its own time base starting at 0 when the move ends. The move starts
    with zero velocity, so a program replacing a moving reference has a velocity step.
    """

    def __init__(self, target_m: float | None, speed_m_s: float, then: Reference | None = None,
                 label: str = "") -> None:
        if not speed_m_s > 0.0:
            raise ValueError("speed_m_s must be > 0")
        self.target_m = target_m
        self.speed_m_s = speed_m_s
        self.then = then
        self.label = label or ("hold" if target_m is None else f"set-point {target_m * 1e3:g} mm")
        self._unit = MinSnapStep(0.0, 1.0, 0.0, 1.0)
        self._u = RefSample()
        self.t0_s = 0.0
        self.x0_m = 0.0 if target_m is None else target_m
        self.d_m = 0.0
        self.move_s = 0.0

    def begin(self, t_s: float, x_from_m: float) -> None:
        """Start at loop time `t_s` from position `x_from_m` (called by the loop; allocates nothing)."""
        target = x_from_m if self.target_m is None else self.target_m
        d = target - x_from_m
        self.t0_s = t_s
        self.x0_m = x_from_m
        self.d_m = d
        self.move_s = min_snap_duration_s(d, self.speed_m_s) if d != 0.0 else 0.0
        if self.then is not None:
            self.then.reset()

    def sample(self, t_s: float, out: RefSample) -> None:
        tau = t_s - self.t0_s
        T = self.move_s
        if tau < T:
            u = self._u
            self._unit.sample(tau / T, u)
            d = self.d_m
            out.x_m = self.x0_m + d * u.x_m
            out.v_m_s = d / T * u.v_m_s
            out.a_m_s2 = d / (T * T) * u.a_m_s2
            out.j_m_s3 = d / (T * T * T) * u.j_m_s3
        elif self.then is None:
            out.x_m = self.x0_m + self.d_m
            out.v_m_s = out.a_m_s2 = out.j_m_s3 = 0.0
        else:
            self.then.sample(tau - T, out)
