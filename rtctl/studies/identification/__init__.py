"""System identification: fit the physical model of `rtctl.hil.plant.hydraulics` to a logged run.

`log` reads and checks a per-cycle CSV log, `simulate` runs the plant's ODE on many short
segments of it at once (numpy), `fit` is the grey-box least-squares fit with standard errors,
`output` writes the model overlay and the residual plots. `rtctl identify` is the command.
"""
