"""The stepper's outcome codes and time-step limit names: plain constants, so that the
trajectory, the command line and the service read them without importing compiled code."""

# advance() outcomes
REACHED_TARGET = 0
CHUNK_DONE = 1
NON_FINITE = 2
DENSITY_LIMIT = 3
SPEED_LIMIT = 4
LEFT_DOMAIN = 5
STEP_BUDGET = 6
NEIGHBOUR_CAPACITY = 7  # not a failure: grow the lists and resume the step
VISCOUS_SOLVE = 8  # the implicit viscous solve failed (sphflow.engine.implicit_viscosity.FAILED_RESIDUAL)

# time-step limits, indices into the counters
LIMIT_SOUND = 0
LIMIT_VISCOUS = 1
LIMIT_FORCE = 2
LIMIT_THERMAL = 3
LIMIT_COURANT = 4  # the incompressible pressure solver's dt <= courant h / |v|max (sphflow.engine.pressure_solver)
LIMIT_TIME_ERROR = 5  # the implicit step's local time-error estimate (sphflow.engine.implicit_viscosity.time_error_limit)
LIMIT_NAMES = ("sound", "viscous", "force", "thermal", "courant", "time_error")
