"""Running a scenario: state set-up, the frame loop, trajectory output and failure reports."""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numba
import numpy as np
import xarray as xr

from sphflow import run_status
from sphflow.version import __version__
from sphflow.build import Build, build_for
from sphflow.derived import Derived, derive
from sphflow.fields import CARRIED, CARRIED_WITH_HEAT, CARRIED_WITH_IMPLICIT, FLUID, KIND_MEANINGS, OUTPUT_FIELDS, carried, frame_columns
from sphflow.engine.forces import MORRIS, VISCOSITY_MEANS, VISCOUS_SCHEMES
from sphflow.engine.kernels import morris_stiffness_ratio
from sphflow.engine.implicit_viscosity import FAILED_RESIDUAL, PICARD_SHORT_STEP
from sphflow.engine.status import (
    CHUNK_DONE, DENSITY_LIMIT, LEFT_DOMAIN, LIMIT_NAMES, NEIGHBOUR_CAPACITY, NON_FINITE,
    REACHED_TARGET, SPEED_LIMIT, STEP_BUDGET, VISCOUS_SOLVE,
)
from sphflow.engine.neighbours import make_grid
from sphflow.particles import build_particles
from sphflow.engine.rheology import thermal_parameters
from sphflow.numerics import explicit_viscous_limit, resolve, scene_temperatures, thermal_limit
from sphflow.spec import Scenario
from sphflow.engine.state import (
    EXPLICIT, IMPLICIT, VISCOSITY_SOLVERS, AcousticPressureSolver, AcousticViscousSolver, Controls, Grid, Neighbours,
    HeatModel, ImplicitHeatModel, NoHeat, NoPressureSolver, NoViscousSolver, Particles, Physics, PressureSolver, StepLog, ViscousSolver,
)
from sphflow.trajectory import TrajectoryWriter, open_run


class SimulationError(RuntimeError):
    """A run that stopped on a numerical failure; frames written before it are kept."""

    def __init__(self, reason: str, *, step: int, time: float, particle: int | None, limit: str):
        super().__init__(reason)
        self.reason = reason
        self.step = step
        self.time = time
        self.particle = particle
        self.limit = limit


class RunCancelled(Exception):
    """Raised by a progress callback to stop a run on request; the file says ``cancelled``."""


OUTPUT_PRECISIONS = {"float64": "f8", "float32": "f4"}  # Scenario.output_precision: the type on disk
# neighbour lists: sized at the start to this times the largest count measured (plus 4), grown to LIST_GROWTH
# times the count that overflowed them
LIST_START_MARGIN = 1.1
LIST_GROWTH = 1.25
RATE_SPAN = 1.0  # [s] of steps after the first chunk before a rate is given


@dataclass
class Progress:
    """What a progress callback receives after every chunk of steps.

    The first chunk compiles the stepper (about a minute on a fresh install, a fraction of
    a second to load the cached code after that), so the rates and the time left leave it
    out: ``warm`` is ``(wall_time, time, steps)`` when the first chunk returned, and
    ``window`` the same at the start of the span the rate is measured over: the later
    half of the time since ``warm`` (a step's cost drifts during a run: over the default
    dam break it grows by half, from 630 to 970 us on one thread, while the spreading fluid
    brings 132, then 396 wall particles within reach, at constant neighbour counts). For the first
    :data:`RATE_SPAN` seconds after ``warm`` the rate and the time left are unknown (0 and
    inf): the default dam break's first steps after compilation, its cheapest, gave an ETA
    43 % short.
    """

    time: float
    t_end: float
    steps: int
    wall_time: float
    frames: int  # in the trajectory file, readable (written in batches: up to a second behind)
    warm: tuple[float, float, int] | None = None
    window: tuple[float, float, int] | None = None

    @property
    def fraction(self) -> float:
        return min(1.0, self.time / self.t_end)

    def _since(self) -> tuple[float, float, int]:
        """Wall time, simulated time and steps since the start of the window (zeros while unknown)."""
        start = self.window or self.warm
        if start is None or self.wall_time - self.warm[0] < RATE_SPAN:
            return 0.0, 0.0, 0
        return self.wall_time - start[0], self.time - start[1], self.steps - start[2]

    @property
    def steps_per_second(self) -> float:
        wall, _, steps = self._since()
        return steps / wall if wall > 0 else 0.0

    @property
    def seconds_left(self) -> float:
        """Wall time to ``t_end`` at the rate over the window (inf while unknown)."""
        wall, sim_time, _ = self._since()
        if wall <= 0 or sim_time <= 0:
            return math.inf
        return max(self.t_end - self.time, 0.0) * wall / sim_time


class _RateWindow:
    """Progress samples ``(wall, time, steps)`` since the first chunk, pruned as the window's
    start (the midpoint between the first sample and the latest) moves on."""

    def __init__(self, first: tuple[float, float, int]):
        self.first = first
        self.samples = collections.deque([first])

    def add(self, sample: tuple[float, float, int]) -> tuple[float, float, int]:
        """Record ``sample``; return the latest earlier sample at or before the midpoint."""
        middle = 0.5 * (self.first[0] + sample[0])
        while len(self.samples) > 1 and self.samples[1][0] <= middle:
            self.samples.popleft()
        start = self.samples[0]
        self.samples.append(sample)
        return start


@dataclass
class RunSummary:
    """Counters of a finished or failed run."""

    steps: int = 0
    wall_time: float = 0.0
    limit_counts: dict = field(default_factory=dict)
    smallest_dt: float = math.inf
    smallest_dt_limit: str = ""
    viscous_solves: int = 0  # implicit viscous steps
    viscous_iterations: int = 0  # their conjugate-gradient iterations, all together
    pressure_solves: int = 0  # incompressible pressure solves (one a step)
    pressure_iterations: int = 0  # their Jacobi iterations, all together
    pressure_error: float = 0.0  # largest average density error reached by a solve
    compression: float = 0.0  # ISPH: the largest compression of the summation density after a step
    heat_solves: int = 0  # implicit conduction solves
    heat_iterations: int = 0  # their conjugate-gradient iterations, all together
    frames: int = 0
    status: str = run_status.RUNNING
    failure_reason: str = ""
    stopped_at_rest: float = -1.0  # time the fluid fell below stop_speed [s]; -1: did not

    def as_attributes(self) -> dict:
        out = {
            "status": self.status,
            "failure_reason": self.failure_reason,
            "steps": self.steps,
            "wall_time_s": self.wall_time,
            "frames": self.frames,
            "smallest_dt_s": self.smallest_dt if math.isfinite(self.smallest_dt) else -1.0,
            "smallest_dt_limit": self.smallest_dt_limit,
            "implicit_viscous_steps": self.viscous_solves,
            "implicit_viscous_iterations": self.viscous_iterations,
            "implicit_viscous_iterations_per_step": self.viscous_iterations / max(self.viscous_solves, 1),
            "stopped_at_rest_s": self.stopped_at_rest,
            "pressure_solves": self.pressure_solves,
            "pressure_iterations": self.pressure_iterations,
            "pressure_iterations_per_step": self.pressure_iterations / max(self.pressure_solves, 1),
            "pressure_density_error_max": self.pressure_error,
            "compression_max": self.compression,
            "implicit_heat_solves": self.heat_solves,
            "implicit_heat_iterations_per_step": self.heat_iterations / max(self.heat_solves, 1),
        }
        for name, count in self.limit_counts.items():
            out[f"steps_limited_by_{name}"] = count
        return out


class Simulation:
    """A scenario's particles, grid and compiled stepping, advanced frame by frame.

    The state lives in the flat records of :mod:`sphflow.engine.state`: ``state`` (the
    particles), ``grid``, ``neighbours``, ``physics``, ``controls`` and ``log``.
    """

    def __init__(self, scenario: Scenario, *, start: bool = True):
        # Start Numba's thread pool before the first compiled call: the prange loops run
        # inside serial compiled callers, which do not launch it, and a parallel region
        # entered with no pool segfaults (seen with Simulation used directly).
        numba.get_num_threads()
        self.state: Particles = build_particles(scenario, derive(scenario))
        # every default and automatic choice, made once (sphflow.numerics): the run steps the resolved spec
        self.scenario, self.choice = resolve(scenario, particles=self.state.n)
        # the compiled build its thread count takes: serial on one thread (sphflow.build)
        self.build: Build = build_for(self.scenario.numerics.threads)
        self.derived: Derived = derive(self.scenario)
        s, d = self.scenario, self.derived
        self.grid: Grid = make_grid(s.domain.lo, s.domain.hi, s.periodic_axes(), d.h, s.dim)
        self.gravity = s.body_force()
        num = s.numerics
        self.scheme = VISCOUS_SCHEMES[num.viscous_scheme]  # (morris_full reduced for constant viscosity)
        self.physics = _physics(s, d, self.scheme, self.gravity)
        self.heat = _heat(s, d, self.state.n)
        self.controls = _controls(s, d, self.scheme)
        self.viscous_solver = _viscous_solver(s, d, self.state)
        self.pressure_solver = _pressure_solver(s, d, self.state)
        self.log = StepLog.start(len(LIMIT_NAMES))
        self._viscous_at_frame = (0, 0)
        self._pressure_at_frame = (0, 0)
        self._counts_at_frame = self.log.limit_counts.copy()
        self._interval_start = (0.0, 0)  # (time, steps) at the previous frame
        # neighbour lists: sized from the count the first pass A measures (Simulation.evaluate), grown on demand
        # (a start at 1.5 times the lattice count held 1.45 times the 3D dam break's largest)
        self.neighbours = Neighbours.allocate(self.state.n, self.grid.ncells, 0,
                                              pair_terms=self.viscous_solver.mode != EXPLICIT)
        st = self.state
        # the arrays the cell sort carries, grouped by shape and type (sphflow.fields)
        self._carried = tuple(
            tuple(getattr(st, name) for name in carried(when, columns, dtype))
            for when, columns, dtype in ((CARRIED, 3, "f8"), (CARRIED, 0, "f8"), (CARRIED, 0, "i8"),
                                         (CARRIED_WITH_HEAT, 0, "f8"), (CARRIED_WITH_HEAT, 0, "i8"),
                                         (CARRIED_WITH_IMPLICIT, 3, "f8"))
        )
        # temperature is written only when there is a heat model
        self.output_fields = [f for f in s.output_fields if not OUTPUT_FIELDS[f].heat_only or s.heat is not None]
        self.t = 0.0
        self.steps = 0
        if start:
            self.start()

    def start(self) -> None:
        """The first compiled calls: sort the initial state and evaluate its rates (for ISPH, its
        start density). ``Simulation(scenario, start=False)`` leaves them to the caller, which may
        first look at what they will compile (:class:`sphflow.warmup.CompileWatch`)."""
        s = self.scenario
        self.evaluate(with_gradient=True)
        if s.numerics.pressure_solver == "isph":
            # incompressible: the density starts at rho0 and the pressure the block asked
            # for (hydrostatic or 0) is the solver's warm start (implicit WCSPH keeps WCSPH's
            # density and equation of state)
            st = self.state
            fluid = st.kind == FLUID
            st.p[:] = np.where(fluid, self.derived.sound_speed**2 * (st.rho - s.material.rho0), 0.0)
            st.rho[:] = s.material.rho0

    # ------------------------------------------------------------ compiled-call plumbing

    @property
    def neighbour_capacity(self) -> int:
        """Neighbours a fluid particle's list holds now (grown on demand)."""
        return self.neighbours.capacity

    def evaluate(self, with_gradient: bool = True) -> None:
        """Sort the current state by cell and evaluate its rates (walls, pass A, pressure,
        pass B; no density or temperature drift). For tests and analysis that set the
        state by hand."""
        row = self.build.sort_by_cell(self.grid, self.neighbours, self.state.pos, self.state.kind, *self._carried,
                           self.physics.heat_on, self.viscous_solver.mode != EXPLICIT)
        if row >= 0:
            raise ValueError(f"particle {self.state.pid[row]} lies outside the domain")
        while self._evaluate_once(with_gradient) > self.neighbours.capacity:
            # sized first from the count measured (the lists are most of a 3D run's memory), then with room to grow
            self._grow_lists(LIST_START_MARGIN if self.neighbours.capacity == 0 else LIST_GROWTH)

    def _allocate_lists(self, capacity: int):
        self.neighbours = self.neighbours.with_capacity(capacity)

    def _grow_lists(self, margin: float = LIST_GROWTH):
        self._allocate_lists(int(margin * self.log.largest_neighbours[0]) + 4)

    def _evaluate_once(self, with_gradient: bool) -> int:
        self.neighbours.threads[0] = self._row_threads()
        # the Python source of the compiled function: its compiled parts are called from here, so its
        # own compile (a fourth copy of the pair loops' machine code, 2.5 s) is not needed
        largest = self.build.evaluate_rates.py_func(self.state, self.grid, self.neighbours, self.physics, self.heat, with_gradient,
                                         0.0, self.viscous_solver.mode != IMPLICIT, self.state.vel)
        self.log.largest_neighbours[0] = largest
        return int(largest)

    def _row_threads(self) -> int:
        """The threads the pair loops share their rows out to (one in the serial build)."""
        return numba.get_num_threads() if self.build.name == "parallel" else 1

    def step_arguments(self, t_target: float, max_chunk: int, resume: bool = False) -> tuple:
        """The arguments of :func:`sphflow.engine.stepper.step_until` for a chunk from the current
        state (their types pick its compiled signature: :mod:`sphflow.warmup` looks it up)."""
        return (self.state, self.grid, self.neighbours, self.physics, self.heat, self.controls, self.viscous_solver,
                self.pressure_solver, self.log, self._carried,
                self.t, float(t_target), int(max_chunk), int(self.scenario.numerics.max_steps - self.steps),
                bool(resume))

    def advance(self, t_target: float, max_chunk: int) -> tuple[int, int]:
        """Step towards ``t_target`` (at most ``max_chunk`` steps); returns (status, row)."""
        resume = False
        self.neighbours.threads[0] = self._row_threads()
        while True:
            t, steps, status, row = self.build.step_until(*self.step_arguments(t_target, max_chunk, resume))
            self.t = t
            self.steps += steps
            max_chunk -= steps
            if status != NEIGHBOUR_CAPACITY:
                return status, row
            self._grow_lists()
            resume = True

    # ------------------------------------------------------------ frames

    def frame(self) -> dict:
        """The current state in particle-id order, as the trajectory's frame variables."""
        st = self.state
        fluid = st.kind == FLUID
        speed2 = np.einsum("ij,ij->i", st.vel, st.vel)
        frame = {
            "time": self.t,
            "step": self.steps,
            "dt": float(self.log.dt[0]),
            "kinetic_energy": float(0.5 * np.sum(st.mass[fluid] * speed2[fluid])),
            "max_speed": float(np.sqrt(speed2[fluid].max())) if fluid.any() else 0.0,
            **self._step_stats(),
            **self._viscous_stats(),
            **self._pressure_stats(),
        }
        order = np.argsort(st.pid)
        # float32 output: the columns rounded here, so a pending frame holds half the bytes (the values on disk
        # are the same: netCDF rounds float64 to float32 as numpy does)
        single = self.scenario.output_precision == "float32"
        for name, values in frame_columns(st, self, self.scenario.dim, self.output_fields).items():
            frame[name] = values[order].astype(np.float32) if single else values[order]
        return frame

    def _viscous_stats(self) -> dict:
        """Implicit viscous steps since the previous frame: mean CG iterations, largest residual."""
        solves, iterations = int(self.log.viscous_solves[0]), int(self.log.viscous_iterations[0])
        ds, di = solves - self._viscous_at_frame[0], iterations - self._viscous_at_frame[1]
        self._viscous_at_frame = (solves, iterations)
        residual = float(self.log.viscous_residual[0])
        self.log.viscous_residual[0] = 0.0
        return {"viscous_iterations": di / ds if ds else 0.0, "viscous_residual": residual}

    def _step_stats(self) -> dict:
        """The steps since the previous frame: the smallest the limits set (and which), the mean
        (the step shortened to land on the frame included), and the limit that set most of them."""
        t0, steps0 = self._interval_start
        taken = self.steps - steps0
        self._interval_start = (self.t, self.steps)
        smallest, limit = float(self.log.interval_smallest_dt[0]), int(self.log.interval_smallest_limit[0])
        self.log.interval_smallest_dt[0] = math.inf
        self.log.interval_smallest_limit[0] = -1
        return {
            "dt_min": smallest if taken else math.nan,
            "dt_min_limit": limit if taken else -1,
            "dt_mean": (self.t - t0) / taken if taken else math.nan,
            # the limit that set the time step most often since the previous frame (-1: no step)
            "dt_limit": self._governing_limit(),
        }

    def _pressure_stats(self) -> dict:
        """Incompressible pressure solves since the previous frame: mean Jacobi iterations, largest density error."""
        solves, iterations = int(self.log.pressure_solves[0]), int(self.log.pressure_iterations[0])
        ds, di = solves - self._pressure_at_frame[0], iterations - self._pressure_at_frame[1]
        self._pressure_at_frame = (solves, iterations)
        err = float(self.log.pressure_error[0])
        self.log.pressure_error[0] = 0.0
        self._pressure_error_max = max(getattr(self, "_pressure_error_max", 0.0), err)
        largest, mean = (float(c) for c in self.log.compression)
        self.log.compression[:] = 0.0
        self._compression_max = max(getattr(self, "_compression_max", 0.0), largest)
        return {"pressure_iterations": di / ds if ds else 0.0, "density_error": err, "compression_max": largest,
                "compression_mean": mean}

    def _governing_limit(self) -> int:
        since = self.log.limit_counts - self._counts_at_frame
        self._counts_at_frame = self.log.limit_counts.copy()
        return int(np.argmax(since)) if since.sum() > 0 else -1

    def describe_failure(self, status: int, row: int) -> tuple[str, str, int | None]:
        """A sentence naming the particle, the step and the limit; the limit's name; the particle id."""
        st, s = self.state, self.scenario
        where = ""
        pid = None
        if row >= 0:
            pid = int(st.pid[row])
            kind = KIND_MEANINGS[int(st.kind[row])]
            pos = ", ".join(f"{v:.6g}" for v in st.pos[row, : s.dim])
            where = f"{kind} particle {pid} at ({pos}) m"
        at = f"at step {self.steps}, t = {self.t:.6g} s"
        rho0, c0 = s.material.rho0, self.derived.sound_speed
        if status == NON_FINITE:
            return f"non-finite position, velocity or density of {where} {at}", "non_finite", pid
        if status == DENSITY_LIMIT:
            dev = st.rho[row] / rho0 - 1.0
            lim = s.numerics.max_density_deviation
            return (f"density of {where} is {st.rho[row]:.6g} kg/m3, {100 * dev:+.1f}% from rho0 "
                    f"(limit {100 * lim:.0f}%) {at}"), "max_density_deviation", pid
        if status == SPEED_LIMIT:
            v = float(np.linalg.norm(st.vel[row]))
            return (f"speed of {where} is {v:.6g} m/s, above the sound speed {c0:.6g} m/s {at}; "
                    "raise the sound speed or lower the time-step factors"), "sound_speed", pid
        if status == LEFT_DOMAIN:
            return f"{where} left the domain {at}", "domain", pid
        if status == STEP_BUDGET:
            return (f"step budget of {s.numerics.max_steps} steps exhausted {at} "
                    f"(t_end = {s.t_end:g} s)"), "max_steps", pid
        if status == VISCOUS_SOLVE:
            num = s.numerics
            residual = float(self.log.viscous_residual[0])
            return (f"implicit viscous solve failed {at}: its residual was left at {residual:.3g} times the force "
                    f"scale, {residual / num.implicit_tolerance:.3g} times numerics.implicit_tolerance "
                    f"({num.implicit_tolerance:g}; a run stops above {FAILED_RESIDUAL:g} times), within "
                    f"numerics.implicit_max_iterations ({num.implicit_max_iterations}); the conjugate gradients ran "
                    "out of iterations or broke down (the viscous operator not positive definite)"), \
                "implicit_tolerance", pid
        return f"unknown failure {status} {at}", "unknown", pid

    def summary_counts(self) -> dict:
        return {name: int(c) for name, c in zip(LIMIT_NAMES, self.log.limit_counts)}


def _physics(s: Scenario, d: Derived, scheme: int, gravity: np.ndarray) -> Physics:
    """The model's constants, with fixed types (one compiled signature for every run)."""
    num, hm = s.numerics, s.heat
    return Physics(
        h=float(d.h), grad_sigma=float(d.kernel_gradient_sigma), kernel_id=int(d.kernel_id), dim=int(s.dim),
        law_id=int(d.law_id), law_params=np.array(d.law_parameters, dtype=np.float64),
        thermal=thermal_parameters(s.material), rho0=float(s.material.rho0), c0=float(d.sound_speed),
        gravity=np.ascontiguousarray(gravity, dtype=np.float64), scheme=int(scheme),
        alpha=float(num.artificial_viscosity), diffusion=float(num.density_diffusion),
        corrected=num.kernel_correction != "off", pair_corrected=num.kernel_correction == "full",
        quadratic=num.kernel_correction == "quadratic",
        viscosity_mean=VISCOSITY_MEANS[num.viscosity_mean],
        heat_on=hm is not None,
    )


def _heat(s: Scenario, d: Derived, n: int) -> HeatModel | ImplicitHeatModel | NoHeat:
    """The heat record: its type decides whether the compiled stepper holds the heat step, and which."""
    hm = s.heat
    if hm is None:
        return NoHeat()
    constants = dict(conductivity=float(hm.conductivity), heat_capacity=float(hm.heat_capacity),
                     ambient_temperature=float(hm.ambient_temperature or 0.0),
                     ambient_exchange=float(hm.ambient_exchange))
    if s.numerics.heat_solver == "explicit":
        return HeatModel(**constants)
    temps = scene_temperatures(s)
    span = max(max(temps) - min(temps), 1.0)  # the scene's temperature range [K]
    return ImplicitHeatModel(
        **constants, tolerance=HEAT_TOLERANCE * span,
        max_iterations=HEAT_MAX_ITERATIONS,
        **{name: np.zeros(n) for name in ("x", "b", "own", "diag", "r", "z", "d", "q")},
        counts=np.zeros(2, np.int64), residual=np.zeros(1),
        time_tolerance=HEAT_TIME_TOLERANCE * span, error_dt=np.array([thermal_limit(s, d)]))


# implicit conduction's CG: stop at an rms Jacobi-scaled residual of this share of the scene's
# temperature range; and at most this many iterations a solve
HEAT_TOLERANCE = 1e-6
HEAT_MAX_ITERATIONS = 2000
# its time-error control: the rms local error a step may leave, as a share of that range
HEAT_TIME_TOLERANCE = 1e-4


def _force_scale(s: Scenario, d: Derived) -> float:
    """The acceleration the implicit step's residual is measured against [m/s2]: the body
    force, or without one the viscous scale nu U / L^2 (a flow driven by its walls)."""
    g = float(np.linalg.norm(s.body_force()))
    if g > 0.0:
        return g
    return max(d.reference_viscosity / s.material.rho0 * d.reference_speed / d.reference_length**2, 1e-300)


def _viscous_solver(s: Scenario, d: Derived, st: Particles) -> ViscousSolver | NoViscousSolver:
    """The implicit viscous step's settings and work arrays (none in explicit runs)."""
    num = s.numerics
    mode = VISCOSITY_SOLVERS[num.viscosity_solver]
    if mode == EXPLICIT:
        return NoViscousSolver(EXPLICIT)
    picard = num.picard_iterations
    rows = st.n
    fluid = st.kind == FLUID
    record = ViscousSolver
    acoustic = {}
    if num.pressure_solver == "implicit_wcsph":
        record = AcousticViscousSolver
        acoustic = {"acoustic": np.zeros(2), "acoustic_sum": np.zeros((rows, 3)), "wall_pairs": np.zeros(rows, np.int64),
                    "acoustic_diag": np.zeros(rows), "divergence": np.zeros(rows), "wall_rate": np.zeros(rows),
                    # a second solve only at steps the flow sets (not at a much shorter thermal step)
                    "picard_short": PICARD_SHORT_STEP,
                    "picard_step": np.array([picard], np.int64), "wall_implicit": np.ones(rows)}
    tr_bdf2 = num.implicit_time_scheme == "tr_bdf2"
    # the theta scheme's steps under the time-error control (TR-BDF2 has none; a tolerance of 1 turns it off)
    controlled = not tr_bdf2 and num.implicit_time_tolerance < 1.0
    return record(
        mode=mode, tr_bdf2=tr_bdf2,
        theta=float(num.implicit_theta),
        stiffness_ratio=morris_stiffness_ratio(num.kernel, s.dim, num.h_over_dx),
        tolerance=float(num.implicit_tolerance),
        force_scale=_force_scale(s, d), fluid_mass=float(st.mass[fluid].sum()),
        max_iterations=int(num.implicit_max_iterations), picard_iterations=picard,
        picard_tolerance=float(num.picard_tolerance), wall_passes=int(num.implicit_wall_passes),
        time_tolerance=float(num.implicit_time_tolerance) if controlled else math.inf,
        velocity_scale=float(d.reference_speed),
        **{name: np.zeros((rows, 3)) for name in ("x", "r", "z", "p", "q", "b", "c", "vstar", "a_old", "guess")},
        tg=np.zeros((rows, 9)), diag=np.zeros(rows), morris_diag=np.zeros(rows), mirror=np.zeros(rows),
        nested_sum=np.zeros((rows, 3)), theta_step=np.ones(1),
        previous=np.array([-10.0, 0.0, -10.0, 0.0]), v_in=np.zeros((rows, 3)),
        # the first step has no error estimate: it is the explicit one, and the controller grows the steps
        error_dt=np.array([explicit_viscous_limit(s, d) if controlled else math.inf]),
        **acoustic,
    )


def _lattice_density(s: Scenario, d: Derived) -> float:
    """The summation density ``m sum_j W(|x_j|)`` of a particle in the full square lattice of
    spacing dx (itself included): the incompressible solver's target, so that the lattice
    the scene starts from is at rest (Wendland C2 at h = 3 dx: within 0.1 % of rho0)."""
    from sphflow.engine.kernels import kernel_value

    reach = int(math.ceil(s.numerics.h_over_dx)) + 1
    axes = np.arange(-reach, reach + 1, dtype=float) * s.dx
    offsets = np.stack(np.meshgrid(*([axes] * s.dim), indexing="ij"), axis=-1).reshape(-1, s.dim)
    r = np.sqrt(np.einsum("ij,ij->i", offsets, offsets))
    r = r[r < d.h]
    return float(d.particle_mass_fluid * kernel_value(s.numerics.kernel, s.dim, r, d.h).sum())


def _pressure_solver(s: Scenario, d: Derived, st: Particles):
    """The pressure record: its type chooses the step (sphflow.engine.stepper)."""
    pm = s.numerics.pressure
    n = st.n
    if pm.solver == "wcsph":
        return NoPressureSolver()
    if pm.solver == "implicit_wcsph":
        return AcousticPressureSolver(courant=float(pm.courant), p_new=np.zeros(n))
    return PressureSolver(
        courant=float(pm.courant), tolerance=float(pm.tolerance), max_error=float(pm.max_error),
        max_iterations=int(pm.max_iterations), p_min=0.0 if pm.clamp else -math.inf,
        kernel_sigma=float(d.kernel_sigma), free_surface=float(pm.free_surface_density),
        lattice_density=_lattice_density(s, d), rho_sum=np.zeros(n), free=np.zeros(n), rho_star=np.zeros(n),
        diag=np.zeros(n), p_new=np.zeros(n), ap=np.zeros((n, 3)), v_start=np.zeros((n, 3)),
        compression_relaxation=float(pm.compression_relaxation),
        spacing=float((d.particle_mass_fluid / s.material.rho0) ** (1.0 / s.dim)), kc=np.zeros((n, 6)),
        cg=np.zeros((4, n)),
    )


def _controls(s: Scenario, d: Derived, scheme: int) -> Controls:
    num = s.numerics
    # implicit conduction has no thermal limit
    thermal_dt = thermal_limit(s, d) if num.heat_solver == "explicit" else math.inf
    return Controls(
        cfl=float(num.cfl), visc_factor=float(num.viscous_dt_factor), force_factor=float(num.force_dt_factor),
        thermal_dt=float(thermal_dt), max_dev=float(num.max_density_deviation),
        # The velocity gradient is needed every step unless the viscosity is constant
        # and the Morris term (which does not use S) carries it; then only frames need it.
        gradient_always=not (scheme == MORRIS and s.material.rheology.model == "newtonian"),
        # walls in reach of fluid enter the pair terms with their own viscosity: with a
        # temperature-dependent law (a cold wall) or a shear-thickening one they can be
        # stiffer than any fluid particle
        walls_eta=True,
    )


def _frame_times(t_end: float, interval: float) -> list[float]:
    """Frame times ``k * interval`` up to ``t_end``, which is always the last one."""
    count = int(math.floor(t_end / interval + 1e-9))
    times = [k * interval for k in range(1, count + 1)]
    if times and abs(times[-1] - t_end) <= 1e-9 * t_end:
        times[-1] = t_end
    elif not times or times[-1] < t_end:
        times.append(t_end)
    return times


class _ProgressBar:
    """The terminal progress bar of ``progress=True``: "starting", then, once the run knows what
    it compiles (:meth:`starting`), "compiling (first run only, about N s)" with N the recorded
    figure for the run's path (:mod:`sphflow.warmup`) or nothing about compiling when the cache
    holds its code; then the rate and the time left."""

    def __init__(self, t_end: float):
        from tqdm import tqdm

        self.tqdm = tqdm
        self.compiling = False
        # the time left is ours (Progress.seconds_left), not tqdm's: tqdm's rate would count
        # the compilation of the first chunk (an ETA of 1:40:33 at step 20 of a 38 s run)
        self.bar = tqdm(total=t_end, unit="s", unit_scale=False, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} s [{elapsed}{postfix}]", postfix="starting")

    def starting(self, expected_s: float | None) -> None:
        """Before the first compiled call: the expected compile seconds, None when nothing compiles."""
        from sphflow.warmup import compiling_text

        self.compiling = expected_s is not None
        self.bar.set_postfix_str(compiling_text(expected_s) if self.compiling else "starting")

    def __call__(self, p: Progress) -> None:
        bar = self.bar
        bar.n = p.time
        left = p.seconds_left
        if math.isfinite(left):
            # tenths below 10 s: a short run's whole remainder is a few seconds
            shown = f"{left:.1f} s" if left < 10 else self.tqdm.format_interval(round(left))
            bar.set_postfix_str(f"{shown} left, {p.steps_per_second:,.0f} steps/s, step {p.steps}", refresh=False)
        elif p.warm:
            bar.set_postfix_str((f"compiled ({p.warm[0]:.1f} s), " if self.compiling else "")
                                + f"measuring the rate, step {p.steps}", refresh=False)
        bar.refresh()

    def close(self) -> None:
        self.bar.close()


def _progress_bar(t_end: float):
    bar = _ProgressBar(t_end)
    return bar, bar.close


def run(
    scenario: Scenario | dict | str,
    output: str | Path | None = None,
    progress: bool | Callable[[Progress], None] = False,
) -> xr.Dataset:
    """Run a scenario; return its trajectory as an :class:`xarray.Dataset`.

    ``scenario`` is a :class:`Scenario`, a dict or a JSON string. With ``output`` the
    trajectory is written there as it goes (NetCDF); otherwise to a temporary file that
    is read back and removed. ``progress`` is ``True`` for a terminal progress bar or a
    callable receiving :class:`Progress` after every chunk of steps (about four times a
    second); it may raise to stop the run, and the frames so far are kept: raising
    :class:`RunCancelled` marks the file ``cancelled``, anything else ``failed``. A callable
    with a ``starting(expected_s)`` method is told once, before anything compiles, the
    expected compile seconds of the run's path, or None when the cache holds its code
    (:class:`sphflow.warmup.CompileWatch`).

    Raises :class:`SimulationError` when the run blows up; the file keeps every frame
    written before, with ``status = "failed"`` and the reason in its attributes.
    """
    import tempfile

    if isinstance(scenario, str):
        scenario = Scenario.model_validate_json(scenario)
    elif isinstance(scenario, dict):
        scenario = Scenario.model_validate(scenario)
    if output is None:
        with tempfile.TemporaryDirectory(prefix="sphflow-") as tmp:
            path = Path(tmp) / "trajectory.nc"
            _run_to_file(scenario, path, progress)
            return open_run(path)
    _run_to_file(scenario, Path(output), progress)
    return open_run(output)


def run_to_file(scenario: Scenario | dict | str, output: str | Path,
                progress: bool | Callable[[Progress], None] = False) -> RunSummary:
    """:func:`run` into ``output`` without reading the trajectory back (the service's workers:
    a large file is never loaded into memory); returns the run's summary."""
    if isinstance(scenario, str):
        scenario = Scenario.model_validate_json(scenario)
    elif isinstance(scenario, dict):
        scenario = Scenario.model_validate(scenario)
    return _run_to_file(scenario, Path(output), progress)


def _run_to_file(scenario: Scenario, path: Path, progress) -> RunSummary:
    previous_threads = numba.get_num_threads()
    close_bar = None
    if progress is True:
        progress, close_bar = _progress_bar(scenario.t_end)
    try:
        return _frame_loop(scenario, path, progress or None)
    finally:
        numba.set_num_threads(previous_threads)
        if close_bar is not None:
            close_bar()


def _frame_loop(scenario: Scenario, path: Path, progress) -> RunSummary:
    from sphflow.warmup import CompileWatch

    wall0 = time.perf_counter()
    sim = Simulation(scenario, start=False)
    # what the run compiles: told to the progress before anything does, its time recorded after
    with CompileWatch(sim, progress):
        sim.start()
        return _frames(scenario, sim, path, progress, wall0)


def _frames(scenario: Scenario, sim: Simulation, path: Path, progress, wall0: float) -> RunSummary:
    st = sim.state
    numba.set_num_threads(sim.scenario.numerics.threads)
    attributes = {
        "title": f"sphflow run: {scenario.name}",
        "sphflow_version": __version__,
        "scenario": scenario.model_dump_json(),
        # every numerics value the run used, after every default and automatic choice (sphflow.numerics)
        "numerics": sim.scenario.numerics.model_dump_json(),
        "numerics_choice": sim.choice.line(),
        "particles_fluid": int(np.sum(st.kind == FLUID)),
        "particles_wall": int(np.sum(st.kind != FLUID)),
        "threads": numba.get_num_threads(),
        "build": sim.build.name,  # the compiled build the thread count took (sphflow.build)
        **sim.derived.as_attributes(),
    }
    writer = TrajectoryWriter(path, dim=scenario.dim, fields=sim.output_fields,
                              kind=sim.state.by_id("kind"), mass=sim.state.by_id("mass"),
                              attributes=attributes, precision=OUTPUT_PRECISIONS[scenario.output_precision],
                              compression=scenario.output_compression)
    summary = RunSummary()
    pending = [sim.frame()]
    moved = False
    last_flush = time.perf_counter()
    # the first compiled call: 20 steps, fewer for large runs (a step of a 3D million-particle run takes seconds,
    # and the first progress comes after this chunk); about 250,000 particle-steps, then a quarter second each
    chunk = max(1, min(20, 250_000 // max(st.n, 1)))
    warm = window = None  # (wall, time, steps) when the first chunk, the one that compiles, returned
    try:
        for t_frame in _frame_times(scenario.t_end, scenario.frame_interval()):
            while True:
                tick = time.perf_counter()
                status, row = sim.advance(t_frame, chunk)
                now = time.perf_counter()
                elapsed = now - tick
                sample = (now - wall0, sim.t, sim.steps)
                if warm is None:
                    warm, rate_window = sample, _RateWindow(sample)
                    window = warm
                else:
                    window = rate_window.add(sample)
                # aim at about a quarter of a second per compiled call
                if elapsed > 0:
                    chunk = int(min(max(chunk * 0.25 / elapsed, 1), 1_000_000))
                if progress is not None:
                    # the frames on disk, not those still pending: a reader (or a restart after
                    # a crash) finds every frame counted here
                    progress(Progress(sim.t, scenario.t_end, sim.steps, now - wall0,
                                      writer.frames_written, warm, window))
                if status == REACHED_TARGET:
                    break
                if status != CHUNK_DONE:
                    reason, limit, pid = sim.describe_failure(status, row)
                    if status == STEP_BUDGET:
                        # the state is sound, only the budget ran out: keep where it got to
                        pending.append(sim.frame())
                    raise SimulationError(reason, step=sim.steps, time=sim.t, particle=pid, limit=limit)
            frame = sim.frame()
            pending.append(frame)
            if time.perf_counter() - last_flush > 1.0:
                writer.append(pending)
                pending = []
                last_flush = time.perf_counter()
            if scenario.stop_speed is not None:
                # at rest only once it has moved: a slow start is not a stop
                moved = moved or frame["max_speed"] >= scenario.stop_speed
                if moved and frame["max_speed"] < scenario.stop_speed:
                    summary.stopped_at_rest = sim.t
                    break
        summary.status = run_status.SUCCEEDED
    except RunCancelled as exc:
        summary.status = run_status.CANCELLED
        summary.failure_reason = str(exc) or "cancelled on request"
        raise
    except BaseException as exc:
        summary.status = run_status.FAILED
        summary.failure_reason = exc.reason if isinstance(exc, SimulationError) else f"{type(exc).__name__}: {exc}"
        raise
    finally:
        writer.append(pending)
        summary.steps = sim.steps
        summary.wall_time = time.perf_counter() - wall0
        summary.limit_counts = sim.summary_counts()
        summary.smallest_dt = float(sim.log.smallest_dt[0])
        summary.viscous_solves = int(sim.log.viscous_solves[0])
        summary.viscous_iterations = int(sim.log.viscous_iterations[0])
        summary.pressure_solves = int(sim.log.pressure_solves[0])
        summary.pressure_iterations = int(sim.log.pressure_iterations[0])
        summary.pressure_error = max(getattr(sim, "_pressure_error_max", 0.0), float(sim.log.pressure_error[0]))
        summary.compression = max(getattr(sim, "_compression_max", 0.0), float(sim.log.compression[0]))
        if isinstance(sim.heat, ImplicitHeatModel):
            summary.heat_solves, summary.heat_iterations = (int(c) for c in sim.heat.counts)
        summary.smallest_dt_limit = LIMIT_NAMES[int(sim.log.smallest_limit[0])] if sim.log.smallest_limit[0] >= 0 else ""
        summary.frames = writer.frames_written
        writer.finish(summary.as_attributes())
    return summary
