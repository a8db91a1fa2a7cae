"""`python -m rtctl.hil.dsp`: the virtual DSP's command line (hil/dsp/cli.py)."""

from rtctl.hil.dsp.cli import main

raise SystemExit(main())
