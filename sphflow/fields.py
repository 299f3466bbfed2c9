"""The per-particle arrays and the output fields: one list each, read by everything else.

:data:`PARTICLE_ARRAYS` lists every per-particle array of the engine with its shape,
type and units. It builds the :class:`~sphflow.engine.state.Particles` record, allocates it,
and says which arrays travel with the particles when the engine sorts them by cell
(``carried``); the rest are recomputed every step.

:data:`OUTPUT_FIELDS` lists what a trajectory can hold per frame besides the positions
(long name, units, and the function of the state it comes from). The spec's
``output_fields``, the trajectory writer, the renderer and the command-line help read it.

Adding a per-particle output takes three edits: its array here (if it is a new one), its
entry in :data:`OUTPUT_FIELDS`, and the compiled pass that fills it.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from sphflow.engine.arrays import (  # noqa: F401 - re-exported: the kinds and arrays, for I/O
    CARRIED, CARRIED_WITH_HEAT, CARRIED_WITH_IMPLICIT, FLUID, KIND_MEANINGS, NOT_CARRIED, PARTICLE_ARRAYS, WALL,
    ParticleArray, allocate_arrays, carried,
)


def _fluid_pressure(st, sim) -> np.ndarray:
    # the pressure solvers' pressure as solved (ISPH's walls 0: they mirror it per pair)
    if sim.scenario.numerics.pressure_solver != "wcsph":
        return st.p.copy()
    # the EOS at the full-step density (walls keep their extrapolated value)
    c2 = sim.derived.sound_speed**2
    return np.where(st.kind == FLUID, c2 * (st.rho - sim.scenario.material.rho0), st.p)


class OutputField(NamedTuple):
    long_name: str
    units: str
    source: Callable  # (particles, simulation) -> array (n,), or (n, 3) for a vector
    label: str  # short label for colour bars
    components: tuple[str, ...] = ()  # a vector: one variable per component, the first dim of these
    heat_only: bool = False  # written only by runs with the heat model


OUTPUT_FIELDS: dict[str, OutputField] = {
    "velocity": OutputField("velocity", "m s-1", lambda st, sim: st.vel, "velocity",
                            components=("vx", "vy", "vz")),
    "density": OutputField("density", "kg m-3", lambda st, sim: st.rho, "density"),
    "pressure": OutputField("pressure", "Pa", _fluid_pressure, "pressure"),
    "viscosity": OutputField("apparent dynamic viscosity", "Pa s", lambda st, sim: st.eta, "apparent viscosity"),
    "shear_rate": OutputField("deformation intensity |D| = sqrt(tr(D D)/2)", "s-1",
                              lambda st, sim: st.shear_rate, "deformation intensity"),
    # S = eta D, so the second invariant of S is eta |D| exactly
    "stress_intensity": OutputField("viscous stress intensity sqrt(tr(S S)/2) = eta |D|; yielded where above tau0",
                                    "Pa", lambda st, sim: st.eta * st.shear_rate, "stress intensity"),
    "temperature": OutputField("temperature", "K", lambda st, sim: st.temp, "temperature", heat_only=True),
    "vorticity": OutputField("vorticity: dv/dx - du/dy in 2D, |curl v| in 3D", "s-1",
                             lambda st, sim: st.vorticity, "vorticity"),
}

VECTOR_COMPONENTS = ("x", "y", "z")


def frame_variables(dim: int, fields) -> dict[str, tuple[str, str]]:
    """Per-frame variable name -> (long name, units), in file order: the positions, then
    the chosen output fields (vectors as one variable per component)."""
    out = {}
    for c in VECTOR_COMPONENTS[:dim]:
        out[c] = (f"position {c}", "m")
    for name, f in OUTPUT_FIELDS.items():
        if name not in fields:
            continue
        if f.components:
            for c, axis in zip(f.components[:dim], VECTOR_COMPONENTS):
                out[c] = (f"{f.long_name} {axis}", f.units)
        else:
            out[name] = (f.long_name, f.units)
    return out


def frame_columns(st, sim, dim: int, fields) -> dict[str, np.ndarray]:
    """The frame variables of the current state, in row order (see :func:`frame_variables`)."""
    out = {c: st.pos[:, a] for a, c in enumerate(VECTOR_COMPONENTS[:dim])}
    for name, f in OUTPUT_FIELDS.items():
        if name not in fields:
            continue
        values = f.source(st, sim)
        if f.components:
            for a, c in enumerate(f.components[:dim]):
                out[c] = values[:, a]
        else:
            out[name] = values
    return out


def kind_mask(ds, kind: str) -> np.ndarray:
    """Boolean mask of the particles of one kind (``"fluid"``, ``"wall"``) of a trajectory, read
    from the ``kind`` flag's meanings (the registry's codes for a file without them)."""
    flag = ds["kind"]
    meanings = str(flag.attrs.get("flag_meanings", "")).split()
    values = flag.attrs.get("flag_values", sorted(KIND_MEANINGS))
    if meanings:
        if kind not in meanings:
            raise ValueError(f"kind {kind!r}: this trajectory's particle kinds are {', '.join(meanings)}")
        code = int(np.asarray(values)[meanings.index(kind)])
    else:
        codes = {name: code for code, name in KIND_MEANINGS.items()}
        if kind not in codes:
            raise ValueError(f"kind {kind!r}: choose one of {', '.join(codes)}")
        code = codes[kind]
    return np.asarray(flag.values) == code


def fluid_mask(ds) -> np.ndarray:
    """Boolean mask of the fluid particles of a trajectory, read from the ``kind`` flag's meanings."""
    return kind_mask(ds, "fluid")
