"""The simulated world: plant physics, disturbance, encoder, the device core, and the virtual DSP.

The physics modules (plant, disturbance, encoder) import only their parameters
(rtctl.params), and the plant the compiler of its kernel (rtctl.jit); the device core
(device.py, which the loopback driver and the virtual DSP share) adds the protocol tables
and the fault specs; only the virtual DSP's command line (dsp.py) reads an rtctl config.
"""
