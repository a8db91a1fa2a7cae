"""Engineering units at the edges, as factors to SI: a value in mm times MM is in metres."""

MM = 1e-3              # millimetre -> m
MA = 1e-3              # milliampere -> A
MS = 1e-3              # millisecond -> s
BAR = 1e5              # bar -> Pa
L_MIN = 1e-3 / 60.0    # litre per minute -> m^3/s
