"""The simulated world: plant physics, disturbance, encoder, the device core, the simulated
servo, and the virtual DSP.

The physics modules (plant, disturbance, encoder) import only their parameters
(rtctl.core.params), and the plant the compiler of its kernel (rtctl.core.jit); the device
core (plant/device.py) adds the protocol tables and the fault specs; the simulated servo
(plant/servo.py: the core with the physics, stepped one period at a time) is what the loopback
driver and the virtual DSP share; only the virtual DSP's command line (dsp/cli.py) reads an
rtctl config.
"""
