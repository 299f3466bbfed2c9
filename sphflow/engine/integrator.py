"""WCSPH's time integration, kick-drift-kick (velocity Verlet), and the helpers every step uses
(the cell sort, the rates of a state, the fluid scan, the time-step limits); the loop is
:func:`sphflow.engine.stepper.step_until`.

Density is a configuration variable, drifted with the positions. One step from ``t`` to
``t + dt`` (two pair passes)::

    v += dt/2 a(t)                                 (fluid rows; walls keep their velocity)
    x += dt v                                      (walls translate with their velocity)
    sort by cell; wall ghost velocities; pass A with v(t + dt/2)  -> drho/dt, S, eta
    rho += dt drho/dt;  p = c^2 (rho - rho0);  wall pressure (Adami 2012)
    pass B -> a(t + dt)
    v += dt/2 a(t + dt)

Both viscous schemes use these two passes. A single pass that returns ``a`` and
``drho/dt`` together (the density then drifting with the rate of the previous pass) was
measured 1.4x faster but is forward Euler for the acoustic pair, whatever the ordering
of the updates: it blew up a hydrostatic tank in 474 steps, as the half-kicked density did.

Kicking density like velocity, by half steps with rates taken at the half-kicked state,
is unconditionally unstable for the acoustic pair (drho/dt depends on v, dv/dt on rho:
the half-step variables then advance by forward Euler); a hydrostatic tank blew up in
500 steps that way. Drifted as here, the acoustic pair is integrated by the symplectic
Euler/leapfrog map, stable for ``c dt`` below the kernel's acoustic limit. The viscous
force uses the half-step velocity (first order in the velocity-dependent terms).

With the heat model, the temperature is stepped by forward Euler after pass B,
``T += dt dT/dt`` (conduction is first order in time anyway; the step is set by the
explicit diffusion limit below).

The step is the smallest of three limits (Morris et al. 1997; Monaghan 1992), four
with heat::

    sound    dt <= cfl h / (c0 + |v|max)
    viscous  dt <= viscous_dt_factor h^2 rho0 / eta_max      (largest viscosity now, walls in
                                                              reach of fluid included; none
                                                              with the implicit viscous step)
    force    dt <= force_dt_factor sqrt(h / |a|max)
    thermal  dt <= thermal_dt_factor h^2 rho0 c_p / k        (constant; inf without heat)

shortened to land exactly on the next frame time. Which limit governed is counted.

After every step the fluid is checked: a non-finite position, velocity or density, a
density deviation beyond ``max_density_deviation``, a speed above the sound speed
(weak compressibility has broken down) or a particle outside the domain stops the run
with the row, the step and the limit; so does an implicit viscous solve that failed.
"""

from __future__ import annotations

import math

from numba import types
from numba.extending import overload

from ._jit import jit, jit_inline, pjit, prange
from .boundary import wall_ghost_velocity, wall_pressure_adami2012
from .forces import accelerations, density_rate_and_gradient, heat_rates, pressure_morris1997
from .implicit_viscosity import viscous_step
from .neighbours import bin_particles, counting_sort, wrap
from .arrays import FLUID
from .implicit_heat import implicit_conduct
from .state import HeatModel, ImplicitHeatModel
from .status import (DENSITY_LIMIT, LIMIT_COURANT, LIMIT_FORCE, LIMIT_SOUND, LIMIT_THERMAL,
                                   LIMIT_VISCOUS, NON_FINITE, SPEED_LIMIT)

# Non-finite test that survives the engine's fastmath flags: with "reassoc" and "nsz"
# together LLVM folds math.isfinite(x + y) to True (measured with Numba 0.68: a NaN
# density or velocity passed scan_fluid and find_offender unseen), while an ordered
# comparison is only folded under "nnan"/"ninf", which _jit never sets.
_LARGEST = 1.7976931348623157e308


@jit
def _finite(x):
    return abs(x) <= _LARGEST


@pjit
def kick(vel, acc, kind, dt):
    """``v += dt a`` on fluid rows (the half kicks of kick-drift-kick take dt/2)."""
    for i in prange(vel.shape[0]):
        if kind[i] == FLUID:
            vel[i, 0] += dt * acc[i, 0]
            vel[i, 1] += dt * acc[i, 1]
            vel[i, 2] += dt * acc[i, 2]


@pjit
def copy_fluid(src, dst, kind):
    """``dst = src`` on fluid rows."""
    for i in prange(src.shape[0]):
        if kind[i] == FLUID:
            dst[i, 0] = src[i, 0]
            dst[i, 1] = src[i, 1]
            dst[i, 2] = src[i, 2]


@pjit
def drift_fluid(a, rate, kind, dt):
    """``a += dt da/dt`` on fluid rows (the density; the temperature)."""
    for i in prange(a.shape[0]):
        if kind[i] == FLUID:
            a[i] += dt * rate[i]


@pjit
def drift(pos, vel, dt, lo, length, periodic):
    """``x += dt v`` for every row, then wrap periodic axes into ``[lo, lo + L)``."""
    for i in prange(pos.shape[0]):
        for a in range(3):
            x = pos[i, a] + dt * vel[i, a]
            if periodic[a]:
                x = wrap(x, lo[a], length[a])
            pos[i, a] = x


@pjit
def _permute_rows(a, order, tmp):
    for i in prange(order.size):
        for k in range(a.shape[1]):
            tmp[i, k] = a[order[i], k]
    for i in prange(order.size):
        for k in range(a.shape[1]):
            a[i, k] = tmp[i, k]


@jit
def _permute(a, order, tmp):
    for i in range(order.size):
        tmp[i] = a[order[i]]
    a[:] = tmp


@jit_inline
def sort_by_cell(grid, nb, pos, kind, vectors, scalars, integers, heat_scalars, heat_integers, implicit_vectors,
                 heat_on, implicit_on):
    """Bin, counting-sort and permute the carried arrays into cell order; returns a bad
    row or -1.

    The carried arrays come as tuples by shape and type, built from
    :data:`sphflow.fields.PARTICLE_ARRAYS` (``pos`` is among ``vectors``, ``kind`` among
    ``integers``: they are given again for the binning and the fluid count); the heat
    ones travel only when there is a heat model, the implicit step's only with it. Also counts the fluid rows before each
    cell into ``fluid_before`` (ncells + 1).
    """
    cell_of = nb.cell_of
    cell_start = nb.cell_start
    fluid_before = nb.fluid_before
    order = nb.order
    tmp_vec = nb.scratch_vec
    tmp_f = nb.scratch_f
    tmp_i = nb.scratch_i
    bad = bin_particles(pos, grid.lo, grid.inv_cell, grid.ncell, cell_of)
    if bad >= 0:
        return bad
    counting_sort(cell_of, cell_start.size - 1, cell_start, order)
    for a in vectors:
        _permute_rows(a, order, tmp_vec)
    for a in scalars:
        _permute(a, order, tmp_f)
    if heat_on:
        for a in heat_scalars:
            _permute(a, order, tmp_f)
        for a in heat_integers:
            _permute(a, order, tmp_i)
    if implicit_on:
        for a in implicit_vectors:
            _permute_rows(a, order, tmp_vec)
    _permute(cell_of, order, tmp_i)
    for a in integers:
        _permute(a, order, tmp_i)
    fluid_before[:] = 0
    for i in range(order.size):
        if kind[i] == FLUID:
            fluid_before[cell_of[i] + 1] += 1
    for c in range(fluid_before.size - 1):
        fluid_before[c + 1] += fluid_before[c]
    return -1


def _conduct(heat, ps, grid, nb, dt):
    heat_rates(ps, grid, nb, heat, dt)
    if dt > 0.0:
        drift_fluid(ps.temp, ps.dtemp, ps.kind, dt)


def heat_step(heat, ps, grid, nb, dt):
    """With the heat model (``heat`` a HeatModel) the conduction rates over the lists pass A built,
    and ``T += dt dT/dt`` when ``dt > 0``; backward Euler for an ImplicitHeatModel
    (:func:`sphflow.engine.implicit_heat.implicit_conduct`); nothing for NoHeat. Compiled callers get only the code of
    their record's type (an isothermal run compiles no heat code)."""
    if isinstance(heat, HeatModel):
        _conduct(heat, ps, grid, nb, dt)


@overload(heat_step)
def _heat_step_for(heat, ps, grid, nb, dt):
    if isinstance(heat, types.BaseNamedTuple) and heat.instance_class is HeatModel:
        return _conduct
    if isinstance(heat, types.BaseNamedTuple) and heat.instance_class is ImplicitHeatModel:
        return implicit_conduct

    def nothing(heat, ps, grid, nb, dt):
        return None
    return nothing


@jit_inline
def evaluate_rates(ps, grid, nb, phys, heat, with_gradient, dt, viscous, fit_velocity):
    """Rates at the current (sorted) state: pass A, the density drift by ``dt``, pass B,
    and with heat the temperature step by ``dt``.

    Returns the largest neighbour count; when it exceeds the lists' capacity nothing
    after pass A has happened (the density is not drifted) and the caller grows the
    lists and calls again. ``dt = 0`` changes no density (the start of a run). Without
    ``viscous`` pass B leaves out the viscous force (the implicit step adds it).
    ``fit_velocity`` is the fluid velocity the viscous terms see (the ghost velocities,
    the velocity gradient, ``|D|`` and ``eta``): ``ps.vel``, or for the implicit step the
    velocity at the start of the step (its viscosity is lagged by one step).
    """
    wall_ghost_velocity(ps, grid, nb, phys, fit_velocity)
    largest = density_rate_and_gradient(ps, grid, nb, phys, with_gradient)
    if largest > nb.nbr.shape[1]:
        return largest
    if dt > 0.0:
        drift_fluid(ps.rho, ps.drho, ps.kind, dt)
    pressure_morris1997(ps.rho, ps.kind, phys.rho0, phys.c0, ps.p)
    wall_pressure_adami2012(ps, grid, nb, phys)
    accelerations(ps, grid, nb, phys, viscous)
    heat_step(heat, ps, grid, nb, dt)
    return largest


@pjit
def scan_fluid(pos, vel, acc, rho, eta, kind, rho0, walls_eta, pair_corrected, kcorr):
    """Reductions over fluid rows: max speed, max |a|, max eta, max |rho/rho0 - 1|, non-finite count.

    With ``walls_eta`` the largest viscosity includes the walls' (0 where no fluid is in
    reach): with a temperature-dependent law a cold wall is stiffer than the fluid on it,
    and its viscosity enters the pair terms (Morris: ``eta_i + eta_j``). With the kernel
    correction in the pair terms (``kernel_correction = "full"``) the viscosity is returned
    times the largest amplification of the viscous pair terms, a Gershgorin bound on the
    largest eigenvalue of the ``B_i``: 1.003 inside the fluid, about 2.5 at most at a free
    surface (the relaxation caps B at 1 / 0.4; the top row has 2 normal to the surface),
    where the uncorrected limit let the explicit step ring.
    """
    vmax = 0.0
    amax = 0.0
    emax = 0.0
    dmax = 0.0
    bmax = 1.0
    bad = 0
    for i in prange(pos.shape[0]):
        if kind[i] != FLUID:
            if walls_eta:
                emax = max(emax, eta[i])
            continue
        v = math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
        a = math.sqrt(acc[i, 0] ** 2 + acc[i, 1] ** 2 + acc[i, 2] ** 2)
        d = abs(rho[i] / rho0 - 1.0)
        s = v + a + d + pos[i, 0] + pos[i, 1] + pos[i, 2] + eta[i]
        if not _finite(s):
            bad += 1
        else:
            vmax = max(vmax, v)
            amax = max(amax, a)
            emax = max(emax, eta[i])
            dmax = max(dmax, d)
            if pair_corrected:
                bmax = max(bmax, _largest_row_sum(kcorr, i))
    return vmax, amax, emax * bmax, dmax, bad


@jit
def _largest_row_sum(kcorr, i):
    """``max_a sum_b |B_ab|`` of row ``i``'s correction tensor (xx, yy, zz, xy, xz, yz)."""
    xy = abs(kcorr[i, 3])
    xz = abs(kcorr[i, 4])
    yz = abs(kcorr[i, 5])
    return max(abs(kcorr[i, 0]) + xy + xz, max(abs(kcorr[i, 1]) + xy + yz, abs(kcorr[i, 2]) + xz + yz))


@jit
def find_offender(pos, vel, acc, rho, eta, kind, rho0, max_dev, c0):
    """First fluid row that breaks a check, and which check (serial; only after a failure)."""
    for i in range(pos.shape[0]):
        if kind[i] != FLUID:
            continue
        s = vel[i, 0] + vel[i, 1] + vel[i, 2] + acc[i, 0] + acc[i, 1] + acc[i, 2]
        s += rho[i] + pos[i, 0] + pos[i, 1] + pos[i, 2] + eta[i]
        if not _finite(s):
            return i, NON_FINITE
    for i in range(pos.shape[0]):
        if kind[i] == FLUID and abs(rho[i] / rho0 - 1.0) > max_dev:
            return i, DENSITY_LIMIT
    for i in range(pos.shape[0]):
        if kind[i] == FLUID and math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2) > c0:
            return i, SPEED_LIMIT
    return -1, 0


@jit
def time_step(vmax, amax, emax, h, c0, rho0, factor, sound, gmin, visc_factor, force_factor, thermal_dt, viscous):
    """The governing limit and its step: ``sound`` (WCSPH) ``factor h / (c0 + |v|max)``, else the
    incompressible solvers' Courant limit ``factor h / |v|max``; the force limit on ``max(|a|max,
    gmin)`` (``gmin`` the body force for those: a fluid at rest does not take an unbounded step);
    with ``viscous`` the explicit viscous limit; ``thermal_dt`` the constant conduction limit, or inf."""
    if sound:
        dt = factor * h / (c0 + vmax)
        limit = LIMIT_SOUND
    else:
        dt = factor * h / vmax if vmax > 0.0 else math.inf
        limit = LIMIT_COURANT
    if viscous and emax > 0.0:
        dv = visc_factor * h * h * rho0 / emax
        if dv < dt:
            dt = dv
            limit = LIMIT_VISCOUS
    a = max(amax, gmin)
    if a > 0.0:
        df = force_factor * math.sqrt(h / a)
        if df < dt:
            dt = df
            limit = LIMIT_FORCE
    if thermal_dt < dt:
        dt = thermal_dt
        limit = LIMIT_THERMAL
    return dt, limit


@jit_inline
def record_step(log, implicit, dt, limit, t, t_target):
    """Log a step's solver and governing limit (counts, the smallest step overall and in the
    frame interval: the limits' step, not the one shortened to land on the frame), shorten it
    to land on ``t_target`` when it would reach it; keep dt and the landing for a resumed
    step. Returns (dt, last)."""
    log.implicit[0] = implicit
    log.limit_counts[limit] += 1
    if dt < log.smallest_dt[0]:
        log.smallest_dt[0] = dt
        log.smallest_limit[0] = limit
    if dt < log.interval_smallest_dt[0]:
        log.interval_smallest_dt[0] = dt
        log.interval_smallest_limit[0] = limit
    last = t + dt >= t_target * (1.0 - 1e-14)
    if last:
        dt = t_target - t
    log.dt[0] = dt
    log.lands[0] = last
    return dt, last


@jit_inline
def wcsph_start(ps, grid, nb, phys, sort_args, dt, implicit, implicit_on):
    """The first half of a kick-drift-kick step: ``v += dt/2 a``, ``x += dt v``, the cell sort
    (the velocity at the step's start kept for the implicit viscous step); returns the row of a
    particle the sort found outside the domain, or -1."""
    vel = ps.vel
    kind = ps.kind
    if implicit:
        copy_fluid(vel, ps.vel_old, kind)
    kick(vel, ps.acc, kind, 0.5 * dt)
    drift(ps.pos, vel, dt, grid.lo, grid.length, grid.periodic)
    return sort_by_cell(grid, nb, ps.pos, kind, sort_args[0], sort_args[1], sort_args[2], sort_args[3],
                        sort_args[4], sort_args[5], phys.heat_on, implicit_on)


@jit_inline
def wcsph_body(ps, grid, nb, phys, heat, ctl, vs, log, dt, last, implicit):
    """The rest of a WCSPH step (module docstring): the rates at ``x(t + dt)`` (pass A, density,
    pressure, pass B; the explicit viscous force unless ``implicit``), the second half kick, and
    with ``implicit`` the viscous step by the theta scheme of :mod:`sphflow.engine.implicit_viscosity`
    (operator splitting, its operator at the velocity before the step). Returns (the largest
    neighbour count, whether the viscous solve failed); above the lists' capacity it stops
    before the kick, and the stepper resumes the step here."""
    with_gradient = ctl.gradient_always or last
    fit_velocity = ps.vel_old if implicit else ps.vel
    largest = evaluate_rates(ps, grid, nb, phys, heat, with_gradient, dt, not implicit, fit_velocity)
    log.largest_neighbours[0] = largest
    if largest > nb.nbr.shape[1]:
        return largest, False
    kick(ps.vel, ps.acc, ps.kind, 0.5 * dt)
    failed = False
    if implicit:
        failed = viscous_step(ps, grid, nb, phys, vs, dt, log)
    return largest, failed
