"""The one stepping loop: ``step_until``, whose step is chosen by the pressure record's type.

Every run steps through :func:`step_until`. A step is four parts, each an overload chosen by
the type of ``pv`` when the caller compiles (as :func:`sphflow.engine.implicit_viscosity.viscous_step`
is by the viscous record's), so a run compiles only its own method::

    dt, limit = step_limit(pv, ...)      the governing time-step limit (then the implicit steps'
                                         time-error limits: time_error_limit(vs), heat_error_limit(heat))
    row = step_start(pv, ...)            before the rates; skipped when a step is resumed
    largest, failed = step_body(pv, ...) the rates and solves; stops at a full neighbour list
    row = step_end(pv, ...)              after them

=======================  ==============================  ==========================  ==================
``pv``                   start                           body                        end
=======================  ==============================  ==========================  ==================
NoPressureSolver (WCSPH) kick, drift, sort                rates at x(t + dt), kick,   nothing
                                                          implicit viscous step
PressureSolver (ISPH)    nothing                          pass A, projection          drift, sort
AcousticPressureSolver   nothing                          pass A, viscous and         drift, sort
(implicit WCSPH)                                          acoustic solve
=======================  ==============================  ==========================  ==================

(after SPlisHSPlasH's TimeStep base class with a subclass per method). After every step the
fluid is checked: a non-finite position, velocity or density, a density deviation beyond
``max_density_deviation``, a speed above the sound speed or a particle outside the domain stops
the run with the row; so does an implicit viscous solve that failed.
"""

from __future__ import annotations

import math

from numba import types
from numba.extending import overload

from ._jit import jit
from .arrays import FLUID
from .integrator import _finite, find_offender, record_step, scan_fluid, time_step, wcsph_body, wcsph_start
from .implicit_heat import heat_error_limit
from .implicit_viscosity import time_error_limit
from .pressure_solver import implicit_wcsph_body, incompressible_end, isph_body
from .state import IMPLICIT, NoPressureSolver, PressureSolver
from .status import (CHUNK_DONE, LEFT_DOMAIN, NEIGHBOUR_CAPACITY, NON_FINITE, REACHED_TARGET,
                                   STEP_BUDGET, VISCOUS_SOLVE)


def _is(record, cls) -> bool:
    return isinstance(record, types.BaseNamedTuple) and record.instance_class is cls


def step_limit(pv, phys, ctl, vmax, amax, emax, gmag, implicit):
    """(dt, limit): WCSPH's sound limit, or the incompressible solvers' Courant limit."""
    raise NotImplementedError("called from compiled code only")


@overload(step_limit)
def _step_limit_for(pv, phys, ctl, vmax, amax, emax, gmag, implicit):
    if _is(pv, NoPressureSolver):
        def sound(pv, phys, ctl, vmax, amax, emax, gmag, implicit):
            return time_step(vmax, amax, emax, phys.h, phys.c0, phys.rho0, ctl.cfl, True, 0.0, ctl.visc_factor,
                             ctl.force_factor, ctl.thermal_dt, not implicit)
        return sound

    def courant(pv, phys, ctl, vmax, amax, emax, gmag, implicit):
        return time_step(vmax, amax, emax, phys.h, phys.c0, phys.rho0, pv.courant, False, gmag, ctl.visc_factor,
                         ctl.force_factor, ctl.thermal_dt, not implicit)
    return courant


def step_start(pv, ps, grid, nb, phys, sort_args, dt, implicit, implicit_on):
    """The part of a step before the rates (-1, or the row of a particle outside the domain)."""
    raise NotImplementedError("called from compiled code only")


@overload(step_start)
def _step_start_for(pv, ps, grid, nb, phys, sort_args, dt, implicit, implicit_on):
    if _is(pv, NoPressureSolver):
        def kick_drift(pv, ps, grid, nb, phys, sort_args, dt, implicit, implicit_on):
            return wcsph_start(ps, grid, nb, phys, sort_args, dt, implicit, implicit_on)
        return kick_drift

    def nothing(pv, ps, grid, nb, phys, sort_args, dt, implicit, implicit_on):
        return -1
    return nothing


def step_body(pv, ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit, vmax, amax, gmag, fluid_count):
    """The rates and solves of a step: (largest neighbour count, whether a viscous solve failed)."""
    raise NotImplementedError("called from compiled code only")


@overload(step_body)
def _step_body_for(pv, ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit, vmax, amax, gmag, fluid_count):
    if _is(pv, NoPressureSolver):
        def wcsph(pv, ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit, vmax, amax, gmag, fluid_count):
            return wcsph_body(ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit)
        return wcsph
    if _is(pv, PressureSolver):
        def isph(pv, ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit, vmax, amax, gmag, fluid_count):
            return isph_body(ps, grid, nb, phys, heat, ctl, vs, pv, log, dt, last, implicit, vmax, gmag, fluid_count)
        return isph

    def acoustic(pv, ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit, vmax, amax, gmag, fluid_count):
        return implicit_wcsph_body(ps, grid, nb, phys, heat, ctl, vs, pv, log, dt, last, vmax, amax, gmag)
    return acoustic


def step_end(pv, ps, grid, nb, phys, sort_args, dt, implicit_on):
    """The part of a step after the rates (-1, or the row of a particle outside the domain)."""
    raise NotImplementedError("called from compiled code only")


@overload(step_end)
def _step_end_for(pv, ps, grid, nb, phys, sort_args, dt, implicit_on):
    if _is(pv, NoPressureSolver):
        def nothing(pv, ps, grid, nb, phys, sort_args, dt, implicit_on):
            return -1
        return nothing

    def drift_sort(pv, ps, grid, nb, phys, sort_args, dt, implicit_on):
        return incompressible_end(ps, grid, nb, phys, sort_args, dt, implicit_on)
    return drift_sort


@jit
def _outside(pos, row):
    """A particle the sort found outside the domain: non-finite (a NaN velocity reaches the position
    in the drift, before any scan) or left it."""
    if not (_finite(pos[row, 0]) and _finite(pos[row, 1]) and _finite(pos[row, 2])):
        return NON_FINITE
    return LEFT_DOMAIN


@jit
def step_until(ps, grid, nb, phys, heat, ctl, vs, pv, log, sort_args, t, t_target, max_chunk, steps_left, resume):
    """Step from ``t`` until ``t_target``, ``max_chunk`` steps, ``steps_left`` or a failure; returns
    ``(t, steps, status, row)`` (``row`` the offending row on failure, else -1).

    Expects the state sorted by cell with its rates evaluated (``ps.acc``); ``sort_args`` are the
    six carried-array tuples of :func:`sphflow.engine.integrator.sort_by_cell`; ``heat`` the heat record
    (NoHeat, HeatModel or ImplicitHeatModel); ``vs`` the viscous
    record (NoViscousSolver or ViscousSolver), ``pv`` the pressure record (module docstring).
    ``log`` records the step, its limit, the smallest step and the solvers' work. On
    ``NEIGHBOUR_CAPACITY`` the step stops in its body; calling again with ``resume`` redoes the body.
    """
    pos = ps.pos
    vel = ps.vel
    acc = ps.acc
    rho = ps.rho
    eta = ps.eta
    kind = ps.kind
    c0 = phys.c0
    rho0 = phys.rho0
    gvec = phys.gravity
    gmag = math.sqrt(gvec[0] ** 2 + gvec[1] ** 2 + gvec[2] ** 2)
    implicit_on = vs.mode == IMPLICIT
    fluid_count = 0
    for i in range(kind.shape[0]):
        if kind[i] == FLUID:
            fluid_count += 1
    steps = 0
    vmax, amax, emax, dmax, bad = scan_fluid(pos, vel, acc, rho, eta, kind, rho0, ctl.walls_eta, phys.pair_corrected,
                                             ps.kernel_correction)
    while t < t_target:
        if resume:
            resume = False
            dt = log.dt[0]
            last = log.lands[0]
            implicit = log.implicit[0]
        else:
            if steps >= max_chunk:
                return t, steps, CHUNK_DONE, -1
            if steps >= steps_left:
                return t, steps, STEP_BUDGET, -1
            implicit = implicit_on
            dt, limit = step_limit(pv, phys, ctl, vmax, amax, emax, gmag, implicit)
            dt, limit = time_error_limit(vs, dt, limit)
            dt, limit = heat_error_limit(heat, dt, limit)
            dt, last = record_step(log, implicit, dt, limit, t, t_target)
            row = step_start(pv, ps, grid, nb, phys, sort_args, dt, implicit, implicit_on)
            if row >= 0:
                return t, steps, _outside(pos, row), row
        largest, failed = step_body(pv, ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit, vmax, amax,
                                    gmag, fluid_count)
        if largest > nb.nbr.shape[1]:
            return t, steps, NEIGHBOUR_CAPACITY, -1
        row = step_end(pv, ps, grid, nb, phys, sort_args, dt, implicit_on)
        if row >= 0:
            return t, steps, _outside(pos, row), row
        t = t_target if last else t + dt
        steps += 1
        if failed:
            return t, steps, VISCOUS_SOLVE, -1
        vmax, amax, emax, dmax, bad = scan_fluid(pos, vel, acc, rho, eta, kind, rho0, ctl.walls_eta,
                                                 phys.pair_corrected, ps.kernel_correction)
        if bad > 0 or dmax > ctl.max_dev or vmax > c0:
            row, status = find_offender(pos, vel, acc, rho, eta, kind, rho0, ctl.max_dev, c0)
            return t, steps, status, row
    return t, steps, REACHED_TARGET, -1
