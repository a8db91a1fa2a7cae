"""`python -m rtctl.hil.dsp ARGS`: the same as `rtctl dsp ARGS` (hil/dsp/cli.py)."""

from rtctl.hil.dsp.cli import main

raise SystemExit(main())
