"""The engine's state as a few flat records, passed whole into the compiled functions.

Each record is a module-level :class:`typing.NamedTuple` of arrays and scalars; units and
shapes are documented here once. The runner builds them once per run
(:meth:`Physics.of`, :meth:`Controls.of`, ...) with fixed Python and NumPy types, so each
compiled entry point has one signature for every scenario (2D or 3D, heat or not).

Numba rules they follow: inside a ``parallel=True`` function the fields are bound to
locals before any ``prange`` loop, one plain assignment each (a write through a
namedtuple field inside ``prange`` is silently lost, numba issues 5872 and 7135; with
Numba 0.68 a tuple-unpacking binding ``pos, dtemp = ps.pos, ps.dtemp`` lost the writes
to ``dtemp`` too: the conduction rates stayed zero), and no record holds another
(nested namedtuples do not lower under ``prange``, numba issue 5703). Records are immutable:
arrays are written in place, scalars are replaced by building a new record.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .arrays import PARTICLE_ARRAYS, allocate_arrays

_ParticlesBase = NamedTuple("_ParticlesBase", [(a.name, np.ndarray) for a in PARTICLE_ARRAYS])


class Particles(_ParticlesBase):
    """Per-particle arrays (structure of arrays); vectors are (n, 3) with z = 0 in 2D.

    The engine keeps the rows sorted by cell; ``pid`` maps each row back to the
    particle's id (its row in the trajectory file). Fields (built from
    :data:`sphflow.fields.PARTICLE_ARRAYS`)::

    """

    __slots__ = ()

    @property
    def n(self) -> int:
        return self.pos.shape[0]

    @classmethod
    def allocate(cls, n: int) -> "Particles":
        return cls(**allocate_arrays(n))

    def by_id(self, name: str) -> np.ndarray:
        """A copy of one array in particle-id order."""
        a = getattr(self, name)
        out = np.empty_like(a)
        out[self.pid] = a
        return out


Particles.__doc__ = Particles.__doc__.rstrip(" ") + "\n".join(
    f"        {a.name:<11} {'(n,)' if a.columns == 0 else f'(n, {a.columns})':<8} {a.dtype}  [{a.units}] {a.doc}"
    for a in PARTICLE_ARRAYS
)


class Grid(NamedTuple):
    """Cell geometry and the per-cell table of neighbour runs (:mod:`sphflow.engine.neighbours`)."""

    lo: np.ndarray  # (3,) lower corner [m]
    length: np.ndarray  # (3,) domain length [m]
    ncell: np.ndarray  # (3,) int64 cells per axis
    inv_cell: np.ndarray  # (3,) 1 / cell size [1/m]
    periodic: np.ndarray  # (3,) bool
    run_pattern: np.ndarray  # (ncells,) int64 the cell's pattern q: where it lies along each axis (end or inside)
    run_first: np.ndarray  # (patterns, max_runs) int64 first cell of the run, relative to the cell (c + run_first[q, k])
    run_last: np.ndarray  # (patterns, max_runs) int64 last cell of the run, relative to the cell
    run_shift: np.ndarray  # (patterns, max_runs, 3) image shift [m]
    run_count: np.ndarray  # (patterns,) int64

    @property
    def ncells(self) -> int:
        return int(np.prod(self.ncell))


class Neighbours(NamedTuple):
    """The cell sort and the neighbour lists pass A builds for pass B."""

    cell_of: np.ndarray  # (n,) int64 cell of each row
    cell_start: np.ndarray  # (ncells + 1,) int64 first row of each cell
    fluid_before: np.ndarray  # (ncells + 1,) int64 fluid rows in the cells before
    order: np.ndarray  # (n,) int64 the sort's permutation
    nbr: np.ndarray  # (n, capacity) int32 neighbours j of fluid rows
    nbr_f: np.ndarray  # (n, capacity) F_ij [m^-(d+2)]: grad_i W_ij = F_ij r_ij
    nbr_n: np.ndarray  # (n,) int64 neighbour count (also beyond the capacity)
    scratch_vec: np.ndarray  # (n, 3) sort scratch
    scratch_f: np.ndarray  # (n,) sort scratch
    scratch_i: np.ndarray  # (n,) int64 sort scratch
    threads: np.ndarray  # (1,) int64 the threads the pair loops deal their row blocks to (neighbours.balanced_row)
    # the implicit viscous operator's pair coefficients (sphflow.engine.implicit_viscosity._pair_coefficients);
    # no rows in explicit runs
    pair_c: np.ndarray  # (n, capacity) Morris coefficient m_j eta_ij |F_ij| s_ij / (rho_i rho_j)
    pair_g: np.ndarray  # (n, capacity, 3) nested divergence's pair vector m_j F_ij g_ij / (rho_i rho_j)
    pair_w: np.ndarray  # (n, capacity, 3) velocity gradient's weight V_j F_ij r_ij

    @staticmethod
    def _lists(n: int, capacity: int, pair_rows: int) -> dict:
        """The arrays sized by the capacity: the lists and the pair coefficients."""
        return dict(nbr=np.zeros((n, capacity), np.int32), nbr_f=np.zeros((n, capacity)),
                    pair_c=np.zeros((pair_rows, capacity)), pair_g=np.zeros((pair_rows, capacity, 3)),
                    pair_w=np.zeros((pair_rows, capacity, 3)))

    @classmethod
    def allocate(cls, n: int, ncells: int, capacity: int, pair_terms: bool = False) -> "Neighbours":
        return cls(
            cell_of=np.zeros(n, np.int64), cell_start=np.zeros(ncells + 1, np.int64),
            fluid_before=np.zeros(ncells + 1, np.int64), order=np.zeros(n, np.int64), nbr_n=np.zeros(n, np.int64),
            scratch_vec=np.zeros((n, 3)), scratch_f=np.zeros(n), scratch_i=np.zeros(n, np.int64),
            threads=np.ones(1, np.int64),
            **cls._lists(n, capacity, n if pair_terms else 0),
        )

    @property
    def capacity(self) -> int:
        return int(self.nbr.shape[1])

    def with_capacity(self, capacity: int) -> "Neighbours":
        return self._replace(**self._lists(self.nbr.shape[0], capacity, self.pair_c.shape[0]))


class Physics(NamedTuple):
    """Constants of the model: kernel, law, equation of state, numerical terms, heat."""

    h: float  # kernel support radius [m]
    grad_sigma: float  # kernel gradient normalisation sigma_d / h^(d+2)
    kernel_id: int
    dim: int
    law_id: int
    law_params: np.ndarray  # the law's parameters (sphflow.engine.rheology)
    thermal: np.ndarray  # (6,) temperature dependence (sphflow.engine.rheology.thermal_parameters)
    rho0: float  # reference density [kg/m3]
    c0: float  # sound speed [m/s]
    gravity: np.ndarray  # (3,) body force per unit mass [m/s2]
    scheme: int  # viscous scheme (sphflow.engine.forces)
    alpha: float  # Monaghan artificial viscosity coefficient
    diffusion: float  # Molteni & Colagrossi density diffusion coefficient
    viscosity_mean: int  # the Morris pair viscosity's mean (sphflow.engine.forces.MEAN_*)
    corrected: bool  # kernel-gradient correction B_i in the velocity gradient (sphflow.engine.forces)
    pair_corrected: bool  # ... and in the viscous pair terms (kernel_correction 'full')
    quadratic: bool  # the velocity gradient of a quadratic fit (kernel_correction 'quadratic', 2D)
    heat_on: bool  # the heat model; False skips every heat computation


class NoHeat(NamedTuple):
    """The heat record of an isothermal run: its type keeps the heat step out of the compiled
    stepper (:func:`sphflow.engine.integrator.heat_step`)."""


class HeatModel(NamedTuple):
    """The heat record of a run with the heat model: the conduction and exchange constants."""

    conductivity: float  # k [W/(m K)]
    heat_capacity: float  # c_p [J/(kg K)]
    ambient_temperature: float  # [K]
    ambient_exchange: float  # h_a [W/(m2 K)] at the free surface; 0: none


# the heat record of implicit conduction (sphflow.engine.implicit_heat): HeatModel's constants, the
# solve's settings and work arrays; a type of its own, so that explicit runs compile none of it
ImplicitHeatModel = NamedTuple("ImplicitHeatModel", [
    *HeatModel.__annotations__.items(),
    ("tolerance", float),  # rms of the Jacobi-scaled residual to stop at [K]
    ("max_iterations", int),  # conjugate-gradient iterations per solve
    ("x", np.ndarray),  # (n,) the iterate [K]
    ("b", np.ndarray),  # (n,) right-hand side
    ("own", np.ndarray),  # (n,) the diagonal's part coupled to no unknown
    ("diag", np.ndarray),  # (n,) Jacobi diagonal
    ("r", np.ndarray),
    ("z", np.ndarray),
    ("d", np.ndarray),
    ("q", np.ndarray),
    ("counts", np.ndarray),  # (2,) int64 solves and their iterations so far
    ("residual", np.ndarray),  # (1,) largest rms residual reached [K] (reset per frame)
    ("time_tolerance", float),  # the local time error a step may leave: rms over the fluid [K]
    ("error_dt", np.ndarray),  # (1,) the step the time-error estimate allows next [s]
])


class Controls(NamedTuple):
    """Time-step limits and checks of the stepper (:mod:`sphflow.engine.integrator`)."""

    cfl: float  # sound limit: dt <= cfl h / (c0 + |v|max)
    visc_factor: float  # viscous limit: dt <= visc_factor h^2 rho0 / eta_max
    force_factor: float  # force limit: dt <= force_factor sqrt(h / |a|max)
    thermal_dt: float  # conduction limit [s] (inf without heat)
    max_dev: float  # largest |rho/rho0 - 1| before the run stops
    gradient_always: bool  # the velocity gradient every step (else only on frames)
    walls_eta: bool  # the largest viscosity counts wall viscosities


class StepLog(NamedTuple):
    """What the stepper records across calls (one-element arrays: written in place)."""

    dt: np.ndarray  # (1,) the step being taken [s]
    smallest_dt: np.ndarray  # (1,) smallest step so far [s]
    smallest_limit: np.ndarray  # (1,) int64 the limit that set it (-1: none yet)
    interval_smallest_dt: np.ndarray  # (1,) smallest step since the last frame, before landing on it [s] (reset per frame)
    interval_smallest_limit: np.ndarray  # (1,) int64 the limit that set it (-1: no step yet)
    lands: np.ndarray  # (1,) bool: the step lands on its target time
    implicit: np.ndarray  # (1,) bool: the step takes the implicit viscous step
    largest_neighbours: np.ndarray  # (1,) int64 largest neighbour count of the last pass A
    limit_counts: np.ndarray  # (limits,) int64 steps each time-step limit governed
    viscous_solves: np.ndarray  # (1,) int64 implicit viscous steps so far
    viscous_iterations: np.ndarray  # (1,) int64 their conjugate-gradient iterations, all together
    viscous_residual: np.ndarray  # (1,) largest residual reached / force scale (reset per frame)
    pressure_solves: np.ndarray  # (1,) int64 pressure solves so far (incompressible solver)
    pressure_iterations: np.ndarray  # (1,) int64 their conjugate-gradient iterations, all together
    pressure_error: np.ndarray  # (1,) largest average density error reached (reset per frame)
    # (2,) ISPH: the largest and the mean max(rho_sum / rho_lattice - 1, 0) of the summation density after a
    # step, the largest of each over the steps since the last frame (reset per frame)
    compression: np.ndarray

    @classmethod
    def start(cls, limits: int) -> "StepLog":
        return cls(np.zeros(1), np.array([math.inf]), np.array([-1], np.int64), np.array([math.inf]),
                   np.array([-1], np.int64), np.zeros(1, np.bool_),
                   np.zeros(1, np.bool_), np.zeros(1, np.int64), np.zeros(limits, np.int64),
                   np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1),
                   np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1), np.zeros(2))


# viscosity solvers (ViscousSolver.mode)
EXPLICIT = 0
IMPLICIT = 1
VISCOSITY_SOLVERS = {"explicit": EXPLICIT, "implicit": IMPLICIT}


class NoViscousSolver(NamedTuple):
    """The viscous-solver record of an explicit run: no work arrays, and its type keeps
    the implicit step out of the compiled stepper (:func:`sphflow.engine.implicit_viscosity.viscous_step`)."""

    mode: int  # EXPLICIT


class ViscousSolver(NamedTuple):
    """Settings and work arrays of the implicit viscous step (:mod:`sphflow.engine.implicit_viscosity`);
    the arrays have no rows in explicit runs."""

    mode: int  # IMPLICIT
    tr_bdf2: bool  # the step by TR-BDF2 (two solves) instead of the theta scheme
    theta: float  # smallest implicit weight of the Morris term's theta scheme (1: backward Euler)
    stiffness_ratio: float  # the Morris operator's largest lattice eigenvalue over its diagonal
    tolerance: float  # residual (mass-weighted rms, as an acceleration) / force scale
    force_scale: float  # [m/s2] |g|, or nu U / L^2 without a body force
    fluid_mass: float  # [kg] total fluid mass (the residual's weight)
    max_iterations: int  # conjugate-gradient iterations per solve
    picard_iterations: int  # solves per step with eta(|D|) updated in between (1: lagged)
    picard_tolerance: float  # stop the Picard loop when eta changes by less than this, relatively
    wall_passes: int  # solves per step with the ghost velocities refitted in between
    time_tolerance: float  # the local time error a step may leave: rms over the fluid, relative to velocity_scale
    velocity_scale: float  # [m/s] the flow's reference speed U
    x: np.ndarray  # (n, 3) the iterate [m/s]
    r: np.ndarray  # (n, 3) residual
    z: np.ndarray  # (n, 3) preconditioned residual
    p: np.ndarray  # (n, 3) search direction
    q: np.ndarray  # (n, 3) B p
    b: np.ndarray  # (n, 3) right-hand side v* + dt a(0)
    c: np.ndarray  # (n, 3) walls' velocities for a(0)
    vstar: np.ndarray  # (n, 3) the velocity after the non-viscous kicks and the explicit part
    a_old: np.ndarray  # (n, 3) viscous acceleration at the velocity before the step (theta < 1)
    guess: np.ndarray  # (n, 3) the extrapolated v(t + dt), kept for TR-BDF2's second stage
    tg: np.ndarray  # (n, 9) eta (grad x)^T
    diag: np.ndarray  # (n,) inverse Jacobi diagonal
    morris_diag: np.ndarray  # (n,) the Morris operator's diagonal sums (per unit dt)
    mirror: np.ndarray  # (n,) the walls' per-pair mirror on the Morris diagonal (per unit dt)
    nested_sum: np.ndarray  # (n, 3) sum_j of the nested divergence's pair vectors
    theta_step: np.ndarray  # (1,) the theta of this step
    previous: np.ndarray  # (4,) the last solve's step number (the limit counts' sum) and dt, the one before's
    v_in: np.ndarray  # (n, 3) the velocity entering the step (v*)
    error_dt: np.ndarray  # (1,) the step the time-error estimate allows next [s] (inf: none)


# implicit WCSPH's viscous-solver record: ViscousSolver's fields and the acoustic term's. A type
# of its own, so that the acoustic code is compiled only into the runs that use it (it added 17 %
# to the cold compile of every implicit run as a branch on a runtime flag)
AcousticViscousSolver = NamedTuple("AcousticViscousSolver", [
    *ViscousSolver.__annotations__.items(),
    ("acoustic", np.ndarray),  # (2,) c0^2 dt / rho0^2 (the pressure's weight in this step's solve), mean acoustic_diag
    ("wall_pairs", np.ndarray),  # (n,) int64 wall neighbours of each fluid row
    ("acoustic_sum", np.ndarray),  # (n, 3) sum_j m_j grad W_ij (fluid and wall neighbours)
    ("acoustic_diag", np.ndarray),  # (n,) the acoustic term's diagonal (per c0^2 dt^2 / rho0^2)
    ("divergence", np.ndarray),  # (n,) the density rate of the iterate (fluid rows; walls: their p(t) part)
    ("wall_rate", np.ndarray),  # (n,) the walls' own rate D_w of the iterate, along their normals
    # a step shorter than this share of the flow's (Courant and force limits) solves once
    # (0: always picard_iterations)
    ("picard_short", float),
    ("picard_step", np.ndarray),  # (1,) int64 this step's Picard solves
    ("wall_implicit", np.ndarray),  # (n,) 1 on wall rows whose pressure change is solved, 0 where it keeps p_w(t)
])


# pressure solvers (PressureSolver.mode)
# pressure solvers: the record's type chooses the step (sphflow.engine.stepper)
PRESSURE_SOLVERS = ("wcsph", "isph", "implicit_wcsph")


class NoPressureSolver(NamedTuple):
    """The pressure record of a WCSPH run (the Morris equation of state in the force pass):
    no settings, no work arrays; its type selects the kick-drift-kick step."""


class AcousticPressureSolver(NamedTuple):
    """Implicit WCSPH's pressure record: the pressure's change is solved in the implicit viscous
    step (its AcousticViscousSolver), the step is set by the flow."""

    courant: float  # dt <= courant h / |v|max
    p_new: np.ndarray  # (n,) the pressure p(t) kept aside during the non-pressure pass B


class PressureSolver(NamedTuple):
    """ISPH's settings and work arrays (:mod:`sphflow.engine.pressure_solver`): the projection by
    conjugate gradients, the free surface by the kernel sum, the Neumann wall mirror."""

    courant: float  # dt <= courant h / |v|max
    tolerance: float  # average density error (relative) the residual may leave, per Courant step
    max_error: float  # and the largest one
    max_iterations: int
    p_min: float  # lowest pressure [Pa]: 0 (clamped, no tension) or -inf
    kernel_sigma: float  # kernel normalisation sigma_d / h^d
    free_surface: float  # rows with rho_sum below this times lattice_density are free surface
    lattice_density: float  # the full lattice's summation density [kg/m3]
    rho_sum: np.ndarray  # (n,) summation density at x(t)
    free: np.ndarray  # (n,) 1 on free-surface rows
    rho_star: np.ndarray  # (n,) the projection's right-hand side
    diag: np.ndarray  # (n,) the Poisson operator's diagonal (the preconditioner)
    p_new: np.ndarray  # (n,) the surface pressures; also keeps the previous pressure during pass B
    ap: np.ndarray  # (n, 3) pressure acceleration
    v_start: np.ndarray  # (n, 3) the velocity at the start of the step (the walls' mirror)
    compression_relaxation: float  # the share of the kernel sum's compression taken out per step
    spacing: float  # the particle spacing (m / rho0)^(1/dim) [m] (the free surface lies half of it out)
    kc: np.ndarray  # (n, 6) the pressure gradient's kernel correction B_i (xx, yy, zz, xy, xz, yz)
    cg: np.ndarray  # (4, n) conjugate-gradient work vectors (residual, preconditioned, direction, product)
