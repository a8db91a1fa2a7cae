"""Nonlinear disturbance observer (Chen et al. 2000; paper Eq. 31; docs/model.md 3.4).

For a channel  q' = -f + k_u u + d  (d enters with +, docs/model.md 2):

    d^   = psi + kd * q^
    psi' = -kd * psi - kd * (kd * q^ - f + k_u u)

so that, with q^ = q, d^' = kd (d - d^): first-order tracking of d with bandwidth kd.
The SMC S/D-Ob applies it to the third observer-canonical state (q = xi3, f = a1 y),
where the stiff a2, a3 terms have moved onto the measured y (docs/model.md 4).

The update is the kernel `dob_step` over the DOB's state array (`DOB_PSI`, `DOB_D_HAT`) and
coefficient array (`DOB_KD`); the state observer's kernel calls it once per sub-step.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rtctl.core.jit import ArrayField, kernel

__all__ = ["ChenDOB", "dob_reset", "dob_step", "DOB_PSI", "DOB_D_HAT", "DOB_STATE_SIZE",
           "DOB_KD", "DOB_COEFF_SIZE"]

Array = npt.NDArray[np.float64]

# State array: psi, d^ (m/s^3). Coefficient array: kd (rad/s).
DOB_PSI, DOB_D_HAT = 0, 1
DOB_STATE_SIZE = 2
DOB_KD = 0
DOB_COEFF_SIZE = 1


@kernel
def dob_reset(st: Array, co: Array, d_hat: float, q_hat: float) -> None:
    """Start at the estimate `d_hat` with the channel state estimate `q_hat`."""
    st[DOB_PSI] = d_hat - co[DOB_KD] * q_hat
    st[DOB_D_HAT] = d_hat


@kernel
def dob_step(st: Array, co: Array, q_hat: float, f: float, ku_u: float, h_s: float,
             q_hat_next: float) -> float:
    """Advance psi by `h_s` (explicit Euler) with the values at the start of the step; return
    d^ at its end."""
    kd = co[DOB_KD]
    psi = st[DOB_PSI]
    psi -= h_s * kd * (psi + kd * q_hat - f + ku_u)
    d = psi + kd * q_hat_next
    st[DOB_PSI] = psi
    st[DOB_D_HAT] = d
    return d


class ChenDOB:
    """Chen's DOB, explicit-Euler discretised; `step` is called once per observer sub-step.

    `state` and `coeffs` are the kernels' arrays (layout: the DOB_* indices), updated in place.
    """

    __slots__ = ("state", "coeffs")

    kd = ArrayField("coeffs", DOB_KD, "bandwidth, rad/s")
    psi = ArrayField("state", DOB_PSI, "the integrator's state, m/s^3")
    d_hat = ArrayField("state", DOB_D_HAT, "the estimate d^, m/s^3")

    def __init__(self, bandwidth_rad_s: float) -> None:
        if not bandwidth_rad_s > 0.0:
            raise ValueError(f"DOB bandwidth must be > 0 rad/s, got {bandwidth_rad_s!r}")
        self.state = np.zeros(DOB_STATE_SIZE)
        self.coeffs = np.zeros(DOB_COEFF_SIZE)
        self.coeffs[DOB_KD] = float(bandwidth_rad_s)

    def reset(self, d_hat: float, q_hat: float) -> None:
        """Start at the estimate `d_hat` with the channel state estimate `q_hat`."""
        dob_reset(self.state, self.coeffs, d_hat, q_hat)

    def step(self, q_hat: float, f: float, ku_u: float, h_s: float, q_hat_next: float) -> float:
        """Advance psi by `h_s` with the values at the start of the step; return d^ at its end.

        `q_hat` / `q_hat_next` are the channel estimate at the start / end of the step,
        `f` and `ku_u` (= k_u * u) the model terms over it.
        """
        return float(dob_step(self.state, self.coeffs, q_hat, f, ku_u, h_s, q_hat_next))
