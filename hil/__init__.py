"""The simulated world: plant physics, disturbance, encoder, the device core, and the virtual DSP.

The physics modules (plant, disturbance, encoder) import only their parameters
(rtctl.core.params), and the plant the compiler of its kernel (rtctl.core.jit); the device
core (plant/device.py, which the loopback driver and the virtual DSP share) adds the protocol
tables and the fault specs; only the virtual DSP's command line (dsp/cli.py) reads an rtctl config.
"""
