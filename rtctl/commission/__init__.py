"""`rtctl commission`: a new rig brought up step by step against its own board, each step's
result written into the rig's config (docs/commissioning.md). `limits` derives every figure
from the config, `realtime` judges the host, `motion` moves the piston, `rigfile` writes."""

STEPS = ("realtime", "link", "polarity", "zero", "null-bias", "jog")
