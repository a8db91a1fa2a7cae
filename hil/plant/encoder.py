"""Piston position sensor: quantisation, optional Gaussian noise, whole-sample delay.

Quantisation rounds to the nearest count, counts = floor(x / resolution + 0.5):
the error is within +-resolution/2 with zero mean, and exact multiples of the
resolution map to their own count despite binary rounding (a truncating floor
would read 0.03 m / 1e-5 m = 2999.9999999999995 as 2999). A floor-counting
incremental encoder is the same with its zero shifted by half a count.
Noise is added to the true position before quantisation, so a reading is
always a whole number of counts, as on the wire.
"""

from __future__ import annotations

import math
import random

from rtctl.core.params import EncoderParams


class Encoder:
    """Samples x once per control period and returns the reading of delay_samples periods ago."""

    def __init__(self, params: EncoderParams) -> None:
        if not params.resolution_m > 0.0:
            raise ValueError("resolution_m must be > 0")
        if params.noise_std_m < 0.0:
            raise ValueError("noise_std_m must be >= 0")
        if params.delay_samples < 0:
            raise ValueError("delay_samples must be >= 0")
        self._p = params
        self._res = params.resolution_m
        self._inv_res = 1.0 / params.resolution_m
        self._noise = params.noise_std_m
        self._n = params.delay_samples + 1
        self._ring = [0] * self._n   # counts; preallocated, written in place
        self._rng = random.Random(params.seed)
        self.reset()

    def reset(self) -> None:
        """Clear the delay line and restart the noise sequence from the seed."""
        self._rng.seed(self._p.seed)
        self._idx = 0
        self._primed = False
        self.last_counts = 0

    def counts(self, x_m: float) -> int:
        """Noise-free, undelayed count of position x_m."""
        return math.floor(x_m * self._inv_res + 0.5)

    def sample_counts(self, x_true_m: float) -> int:
        """One period's reading in counts (noisy, delayed).

        Before delay_samples readings exist, the first reading is repeated
        (the piston is taken to have rested there).
        """
        x = x_true_m
        if self._noise > 0.0:
            x += self._rng.gauss(0.0, self._noise)
        c = math.floor(x * self._inv_res + 0.5)
        ring = self._ring
        if not self._primed:
            for j in range(self._n):
                ring[j] = c
            self._primed = True
        idx = self._idx
        ring[idx] = c
        idx += 1
        if idx == self._n:
            idx = 0
        self._idx = idx
        out = ring[idx]        # the oldest slot: written delay_samples calls ago
        self.last_counts = out
        return out

    def sample(self, x_true_m: float) -> float:
        """One period's reading in m (noisy, quantised, delayed)."""
        return self.sample_counts(x_true_m) * self._res

    @property
    def delay_samples(self) -> int:
        return self._n - 1
