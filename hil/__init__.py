"""The simulated world: plant physics, disturbance, encoder, and the virtual DSP.

The physics modules (params, plant, disturbance, encoder) import nothing from
the rest of the project.
"""
