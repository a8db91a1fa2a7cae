"""A virtual DSP wired as a rig may be on its first day: the valve's leads swapped (positive
current retracts), the encoder's zero off the retracted end stop, its count direction
reversed. The board's firmware is unchanged (it does not know); `rtctl commission` must find
each and write the host's correction into the rig config."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Wiring:
    """How the simulated rig is wired (the defaults: as designed)."""

    valve_leads_swapped: bool = False
    encoder_reversed: bool = False
    encoder_zero_counts: int = 0      # the count the encoder reads at the retracted end stop


class SwappedLeads:
    """The plant as the valve sees the board's current through swapped leads."""

    __slots__ = ("plant",)

    def __init__(self, plant) -> None:
        self.plant = plant

    def reset(self, x0_m: float) -> None:
        self.plant.reset(x0_m)

    def step(self, current_a: float, force_n: float, dt_s: float) -> None:
        self.plant.step(-current_a, force_n, dt_s)

    @property
    def x_m(self) -> float:
        return self.plant.x_m

    @property
    def at_end_stop(self) -> bool:
        return self.plant.at_end_stop


class MountedEncoder:
    """The encoder as mounted: its count direction and zero."""

    __slots__ = ("encoder", "sign", "zero")

    def __init__(self, encoder, wiring: Wiring) -> None:
        self.encoder = encoder
        self.sign = -1 if wiring.encoder_reversed else 1
        self.zero = wiring.encoder_zero_counts

    def reset(self) -> None:
        self.encoder.reset()

    def sample_counts(self, x_true_m: float) -> int:
        return self.zero + self.sign * self.encoder.sample_counts(x_true_m)


def apply(servo, wiring: Wiring) -> None:
    """Wire the simulated servo as `wiring` says (before it is first reset)."""
    if wiring.valve_leads_swapped:
        servo.plant = SwappedLeads(servo.plant)
    if wiring.encoder_reversed or wiring.encoder_zero_counts:
        servo.encoder = MountedEncoder(servo.encoder, wiring)
