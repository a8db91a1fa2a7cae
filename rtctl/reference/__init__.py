"""Reference generator (the paper's "off-line simulator"): x_d and its derivatives.

Every generator gives x_d and its exact derivatives up to x_d''' (never by
differencing). `Reference.sample` runs once per control period: it fills a
`RefSample` in place and allocates nothing.

The interface and the unshaped step are in `base`, the min-snap blend and the
references built on it in `min_snap`, the exact prefilter in `prefilter`, the
sines in `sines`, and the CSV profile in `profile_csv`; all are importable from here.
"""

from rtctl.reference.base import RawStep, Reference, RefSample
from rtctl.reference.min_snap import (
    MIN_SNAP_PEAK_SPEED, MinSnapStep, Setpoints, min_snap_blend, min_snap_duration_s,
)
from rtctl.reference.prefilter import (
    PREFILTER_PEAK_SPEED, FourthOrderPrefilter, PrefilterStep, prefilter_omega_for_speed,
)
from rtctl.reference.profile_csv import CsvProfile, read_profile_csv
from rtctl.reference.sines import Chirp, MultiSine, Sine

__all__ = [
    "MIN_SNAP_PEAK_SPEED", "PREFILTER_PEAK_SPEED", "Chirp", "CsvProfile", "FourthOrderPrefilter",
    "MinSnapStep", "MultiSine", "PrefilterStep", "RawStep", "RefSample", "Reference",
    "Setpoints", "Sine", "min_snap_blend", "min_snap_duration_s", "prefilter_omega_for_speed",
    "read_profile_csv",
]
