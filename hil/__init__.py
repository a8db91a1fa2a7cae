"""The simulated world: plant physics, disturbance, encoder, the device core, and the virtual DSP.

The physics modules (plant, disturbance, encoder; their parameters are rtctl.params) and
the device core (device.py, which the loopback driver and the virtual DSP share) import
nothing above the protocol tables; only the virtual DSP's command line (dsp.py) reads an
rtctl config.
"""
