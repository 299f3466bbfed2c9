"""The particle kinds and the per-particle arrays of the engine, one table.

:data:`PARTICLE_ARRAYS` lists every per-particle array with its shape, type and units. It
builds the :class:`~sphflow.engine.state.Particles` record, allocates it, and says which
arrays travel with the particles when the engine sorts them by cell (``carried``); the
rest are recomputed every step.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# particle kinds (the trajectory's ``kind`` flag)
FLUID = 0
WALL = 1
KIND_MEANINGS = {FLUID: "fluid", WALL: "wall"}

# when an array is permuted by the cell sort
NOT_CARRIED = ""  # recomputed every step
CARRIED = "always"
CARRIED_WITH_HEAT = "heat"  # only runs with the heat model carry them
CARRIED_WITH_IMPLICIT = "implicit"  # only runs with the implicit viscous step carry them


class ParticleArray(NamedTuple):
    name: str
    columns: int  # 0: shape (n,); k: shape (n, k)
    dtype: str
    units: str
    doc: str
    carried: str = NOT_CARRIED


PARTICLE_ARRAYS: tuple[ParticleArray, ...] = (
    # state
    ParticleArray("pos", 3, "f8", "m", "position (z = 0 in 2D)", CARRIED),
    ParticleArray("vel", 3, "f8", "m s-1", "velocity; walls: their prescribed velocity", CARRIED),
    ParticleArray("to_surface", 3, "f8", "m", "walls: offset to the nearest wall surface point (0: none in reach)",
                  CARRIED),
    ParticleArray("rho", 0, "f8", "kg m-3", "density; walls: from the fluid around them (Adami 2012)", CARRIED),
    ParticleArray("mass", 0, "f8", "kg", "mass (kg m-1 per unit depth in 2D)", CARRIED),
    ParticleArray("eta", 0, "f8", "Pa s", "apparent viscosity; 0 on walls with no fluid within h", CARRIED),
    ParticleArray("kind", 0, "i8", "1", "FLUID or WALL", CARRIED),
    ParticleArray("pid", 0, "i8", "1", "particle id: the particle's row in the trajectory", CARRIED),
    ParticleArray("temp", 0, "f8", "K", "temperature; adiabatic walls: the fluid's around them", CARRIED_WITH_HEAT),
    ParticleArray("fixed_temp", 0, "i8", "1", "1 on walls held at a fixed temperature", CARRIED_WITH_HEAT),
    ParticleArray("temp_rate", 0, "f8", "K s-1",
                  "implicit conduction: the last step's (T(t + dt) - T(t)) / dt (its time-error estimate)",
                  CARRIED_WITH_HEAT),
    ParticleArray("vel_old", 3, "f8", "m s-1", "velocity at the start of the step (implicit viscous step)",
                  CARRIED_WITH_IMPLICIT),
    ParticleArray("vel_prev", 3, "f8", "m s-1",
                  "velocity at the start of the previous step (the implicit step's extrapolated first guess)",
                  CARRIED_WITH_IMPLICIT),
    ParticleArray("vel_prev2", 3, "f8", "m s-1",
                  "velocity at the start of the step before the previous one (the same)",
                  CARRIED_WITH_IMPLICIT),
    ParticleArray("visc_acc", 3, "f8", "m s-2",
                  "the last implicit step's viscous acceleration (v(t + dt) - v*) / dt (its time-error estimate)",
                  CARRIED_WITH_IMPLICIT),
    # rates and derived per-particle quantities, recomputed every step
    ParticleArray("acc", 3, "f8", "m s-2", "dv/dt"),
    ParticleArray("drho", 0, "f8", "kg m-3 s-1", "drho/dt"),
    ParticleArray("p", 0, "f8", "Pa", "pressure"),
    ParticleArray("vvisc", 3, "f8", "m s-1", "velocity the viscous terms see (walls: ghost velocity)"),
    ParticleArray("ghost_fitted", 0, "i8", "1", "walls: 1 where the ghost velocity comes from the fit"),
    ParticleArray("stress", 6, "f8", "Pa", "viscous stress S = eta D: xx, yy, zz, xy, xz, yz"),
    ParticleArray("kernel_correction", 6, "f8", "1",
                  "B = (-sum_j V_j F_ij r_ij (x) r_ij)^-1: xx, yy, zz, xy, xz, yz (sphflow.engine.forces); identity on walls"),
    ParticleArray("stress_t", 9, "f8", "Pa", "eta (grad v)^T, row-major (the morris_full scheme)"),
    ParticleArray("nested_share", 0, "f8", "1",
                  "the nested term's viscosity over eta (morris_full; sphflow.engine.forces.nested_viscosity_share)"),
    ParticleArray("shear_rate", 0, "f8", "s-1", "|D| = sqrt(tr(D D) / 2), D = grad v + grad v^T"),
    ParticleArray("vorticity", 0, "f8", "s-1", "dv/dx - du/dy in 2D; |curl v| in 3D"),
    ParticleArray("dtemp", 0, "f8", "K s-1", "dT/dt"),
    ParticleArray("tghost", 0, "f8", "K", "temperature conduction sees (fixed-temperature walls: ghost value)"),
)


def allocate_arrays(n: int) -> dict[str, np.ndarray]:
    """Zeroed arrays for ``n`` particles, by name (``pid`` counts up)."""
    out = {}
    for a in PARTICLE_ARRAYS:
        shape = (n,) if a.columns == 0 else (n, a.columns)
        out[a.name] = np.zeros(shape, dtype=a.dtype)
    out["pid"][:] = np.arange(n)
    return out


def carried(when: str, columns: int, dtype: str) -> tuple[str, ...]:
    """Names of the arrays the cell sort permutes (``when``: CARRIED, CARRIED_WITH_HEAT, CARRIED_WITH_IMPLICIT)
    of one shape and type; the sort takes each such group as one tuple."""
    return tuple(a.name for a in PARTICLE_ARRAYS if a.carried == when and a.columns == columns and a.dtype == dtype)
