"""Nonlinear disturbance observer (Chen et al. 2000; paper Eq. 31; docs/model.md 3.4).

For a channel  q' = -f + k_u u + d  (d enters with +, docs/model.md 2):

    d^   = psi + kd * q^
    psi' = -kd * psi - kd * (kd * q^ - f + k_u u)

so that, with q^ = q, d^' = kd (d - d^): first-order tracking of d with bandwidth kd.
The SMC S/D-Ob applies it to the third observer-canonical state (q = xi3, f = a1 y),
where the stiff a2, a3 terms have moved onto the measured y (docs/model.md 4).
"""

from __future__ import annotations

__all__ = ["ChenDOB"]


class ChenDOB:
    """Chen's DOB, explicit-Euler discretised; `step` is called once per observer sub-step."""

    __slots__ = ("kd", "psi", "d_hat")

    def __init__(self, bandwidth_rad_s: float) -> None:
        if not bandwidth_rad_s > 0.0:
            raise ValueError(f"DOB bandwidth must be > 0 rad/s, got {bandwidth_rad_s!r}")
        self.kd = float(bandwidth_rad_s)
        self.psi = 0.0
        self.d_hat = 0.0

    def reset(self, d_hat: float, q_hat: float) -> None:
        """Start at the estimate `d_hat` with the channel state estimate `q_hat`."""
        self.psi = d_hat - self.kd * q_hat
        self.d_hat = d_hat

    def step(self, q_hat: float, f: float, ku_u: float, h_s: float, q_hat_next: float) -> float:
        """Advance psi by `h_s` with the values at the start of the step; return d^ at its end.

        `q_hat` / `q_hat_next` are the channel estimate at the start / end of the step,
        `f` and `ku_u` (= k_u * u) the model terms over it.
        """
        kd = self.kd
        self.psi -= h_s * kd * (self.psi + kd * q_hat - f + ku_u)
        d = self.psi + kd * q_hat_next
        self.d_hat = d
        return d
