"""Time integration: kick-drift-kick (velocity Verlet) with an adaptive step.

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
    viscous  dt <= viscous_dt_factor h^2 rho0 / eta_max      (largest fluid viscosity now)
    force    dt <= force_dt_factor sqrt(h / |a|max)
    thermal  dt <= thermal_dt_factor h^2 rho0 c_p / k        (constant; inf without heat)

shortened to land exactly on the next frame time. Which limit governed is counted.

After every step the fluid is checked: a non-finite position, velocity or density, a
density deviation beyond ``max_density_deviation``, a speed above the sound speed
(weak compressibility has broken down) or a particle outside the domain stops the run
with the row, the step and the limit.
"""

from __future__ import annotations

import math


from sphflow._jit import jit, pjit, prange
from sphflow.boundary import wall_ghost_velocity, wall_pressure_adami2012
from sphflow.forces import accelerations, density_rate_and_gradient, heat_rates, pressure_morris1997
from sphflow.neighbours import bin_particles, counting_sort
from sphflow.particles import FLUID

# advance() outcomes
REACHED_TARGET = 0
CHUNK_DONE = 1
NON_FINITE = 2
DENSITY_LIMIT = 3
SPEED_LIMIT = 4
LEFT_DOMAIN = 5
STEP_BUDGET = 6
NEIGHBOUR_CAPACITY = 7  # not a failure: grow the lists and resume the step

# Non-finite test that survives the engine's fastmath flags: with "reassoc" and "nsz"
# together LLVM folds math.isfinite(x + y) to True (measured with Numba 0.68: a NaN
# density or velocity passed scan_fluid and find_offender unseen), while an ordered
# comparison is only folded under "nnan"/"ninf", which _jit never sets.
_LARGEST = 1.7976931348623157e308


@jit
def _finite(x):
    return abs(x) <= _LARGEST


# time-step limits, indices into the counters
LIMIT_SOUND = 0
LIMIT_VISCOUS = 1
LIMIT_FORCE = 2
LIMIT_THERMAL = 3
LIMIT_NAMES = ("sound", "viscous", "force", "thermal")


@pjit
def kick(vel, acc, kind, half_dt):
    """``v += dt/2 a`` on fluid rows."""
    for i in prange(vel.shape[0]):
        if kind[i] == FLUID:
            vel[i, 0] += half_dt * acc[i, 0]
            vel[i, 1] += half_dt * acc[i, 1]
            vel[i, 2] += half_dt * acc[i, 2]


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
                x = lo[a] + (x - lo[a]) % length[a]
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


@jit
def sort_by_cell(
    pos, vel, rho, mass, eta, kind, pid, to_surface, temp, fixed_temp, cell_of, cell_start, fluid_before, order,
    tmp_vec, tmp_f, tmp_i, lo, inv_cell, ncell, heat_on,
):
    """Bin, counting-sort and permute the state into cell order; returns a bad row or -1.

    The temperatures only travel with the particles when there is a heat model. Also
    counts the fluid rows before each cell into ``fluid_before`` (ncells + 1).
    """
    bad = bin_particles(pos, lo, inv_cell, ncell, cell_of)
    if bad >= 0:
        return bad
    counting_sort(cell_of, cell_start.size - 1, cell_start, order)
    _permute_rows(pos, order, tmp_vec)
    _permute_rows(vel, order, tmp_vec)
    _permute_rows(to_surface, order, tmp_vec)
    _permute(rho, order, tmp_f)
    _permute(mass, order, tmp_f)
    _permute(eta, order, tmp_f)
    if heat_on:
        _permute(temp, order, tmp_f)
        _permute(fixed_temp, order, tmp_i)
    _permute(cell_of, order, tmp_i)
    _permute(pid, order, tmp_i)
    for i in range(order.size):
        tmp_i[i] = kind[order[i]]
    for i in range(order.size):
        kind[i] = tmp_i[i]
    fluid_before[:] = 0
    for i in range(order.size):
        if kind[i] == FLUID:
            fluid_before[cell_of[i] + 1] += 1
    for c in range(fluid_before.size - 1):
        fluid_before[c + 1] += fluid_before[c]
    return -1


@jit
def evaluate_rates(
    pos, vel, rho, mass, kind, to_surface, acc, drho, p, vvisc, stress, stress_t, eta, shear_rate,
    temp, fixed_temp, dtemp, tghost, nbr, nbr_f, nbr_n,
    cell_of, cell_start, fluid_before, lo, inv_cell, ncell, periodic, length,
    run_first, run_last, run_shift, run_count,
    h, grad_sigma, kid, dim, law, law_params, thermal, heat, rho0, c0, gravity,
    scheme, alpha, diffusion, with_gradient, dt,
):
    """Rates at the current (sorted) state: pass A, the density drift by ``dt``, pass B,
    and with heat the temperature step by ``dt``.

    Returns the largest neighbour count; when it exceeds the lists' capacity nothing
    after pass A has happened (the density is not drifted) and the caller grows the
    lists and calls again. ``dt = 0`` changes no density (the start of a run).
    """
    heat_on = heat[0] > 0.0
    wall_ghost_velocity(
        pos, vel, rho, mass, kind, to_surface, cell_of, cell_start, fluid_before, run_first, run_last,
        run_shift, run_count, lo, inv_cell, ncell, periodic, length, h, kid, dim, vvisc,
        temp, fixed_temp, heat_on, tghost,
    )
    largest = density_rate_and_gradient(
        pos, vel, vvisc, rho, mass, kind, cell_of, cell_start, fluid_before, run_first, run_last, run_shift,
        run_count, h, grad_sigma, kid, dim, law, law_params, thermal, temp, c0, diffusion, with_gradient,
        nbr, nbr_f, nbr_n, drho, stress, stress_t, eta, shear_rate,
    )
    if largest > nbr.shape[1]:
        return largest
    if dt > 0.0:
        drift_fluid(rho, drho, kind, dt)
    pressure_morris1997(rho, kind, rho0, c0, p)
    wall_pressure_adami2012(
        pos, rho, p, kind, cell_of, cell_start, fluid_before, run_first, run_last, run_shift, run_count,
        h, kid, dim, gravity, rho0, c0, temp, fixed_temp, heat_on,
    )
    accelerations(
        pos, vel, vvisc, rho, p, mass, kind, stress, stress_t, eta, nbr, nbr_f, nbr_n,
        length, periodic, gravity, scheme, alpha, c0, h, acc,
    )
    if heat_on:
        heat_rates(pos, rho, mass, kind, tghost, fixed_temp, nbr, nbr_f, nbr_n, length, periodic, heat, dtemp)
        if dt > 0.0:
            drift_fluid(temp, dtemp, kind, dt)
    return largest


@pjit
def scan_fluid(pos, vel, acc, rho, eta, kind, rho0, walls_eta):
    """Reductions over fluid rows: max speed, max |a|, max eta, max |rho/rho0 - 1|, non-finite count.

    With ``walls_eta`` the largest viscosity includes the walls' (0 where no fluid is in
    reach): with a temperature-dependent law a cold wall is stiffer than the fluid on it,
    and its viscosity enters the pair terms (Morris: ``eta_i + eta_j``).
    """
    vmax = 0.0
    amax = 0.0
    emax = 0.0
    dmax = 0.0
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
    return vmax, amax, emax, dmax, bad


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
def time_step(vmax, amax, emax, h, c0, rho0, cfl, visc_factor, force_factor, thermal_dt):
    """The governing limit and its step (``thermal_dt``: the constant conduction limit, or inf)."""
    dt = cfl * h / (c0 + vmax)
    limit = LIMIT_SOUND
    if emax > 0.0:
        dv = visc_factor * h * h * rho0 / emax
        if dv < dt:
            dt = dv
            limit = LIMIT_VISCOUS
    if amax > 0.0:
        df = force_factor * math.sqrt(h / amax)
        if df < dt:
            dt = df
            limit = LIMIT_FORCE
    if thermal_dt < dt:
        dt = thermal_dt
        limit = LIMIT_THERMAL
    return dt, limit


@jit
def advance(
    pos, vel, rho, mass, kind, pid, to_surface, acc, drho, p, vvisc, stress, stress_t, eta, shear_rate,
    temp, fixed_temp, dtemp, tghost, nbr, nbr_f, nbr_n,
    cell_of, cell_start, fluid_before, order, tmp_vec, tmp_f, tmp_i,
    lo, length, inv_cell, ncell, periodic, run_first, run_last, run_shift, run_count,
    h, grad_sigma, kid, dim, law, law_params, thermal, heat, rho0, c0, gravity,
    scheme, alpha, diffusion, gradient_always,
    cfl, visc_factor, force_factor, thermal_dt, max_dev,
    t, t_target, max_chunk, steps_left, resume, limit_counts, dt_stats,
):
    """Step from ``t`` until ``t_target``, ``max_chunk`` steps, or a failure.

    Expects the acceleration of the current state in ``acc``. Returns
    ``(t, steps, status, row)``; ``row`` is the offending row on failure, else -1.
    ``dt_stats`` holds (dt of the step, smallest dt, limit of the smallest dt, whether the
    step lands on ``t_target``, largest neighbour count). On ``NEIGHBOUR_CAPACITY`` the
    step stops after its drift; calling again with ``resume`` finishes it.
    """
    steps = 0
    vmax, amax, emax, dmax, bad = scan_fluid(pos, vel, acc, rho, eta, kind, rho0, thermal[0] != 0.0)
    while t < t_target:
        if resume:
            resume = False
            dt = dt_stats[0]
            last = dt_stats[3] > 0.0
        else:
            if steps >= max_chunk:
                return t, steps, CHUNK_DONE, -1
            if steps >= steps_left:
                return t, steps, STEP_BUDGET, -1
            dt, limit = time_step(vmax, amax, emax, h, c0, rho0, cfl, visc_factor, force_factor, thermal_dt)
            limit_counts[limit] += 1
            if dt < dt_stats[1]:
                dt_stats[1] = dt
                dt_stats[2] = limit
            last = t + dt >= t_target * (1.0 - 1e-14)
            if last:
                dt = t_target - t
            dt_stats[0] = dt
            dt_stats[3] = 1.0 if last else 0.0
            kick(vel, acc, kind, 0.5 * dt)
            drift(pos, vel, dt, lo, length, periodic)
            row = sort_by_cell(
                pos, vel, rho, mass, eta, kind, pid, to_surface, temp, fixed_temp, cell_of, cell_start, fluid_before, order,
                tmp_vec, tmp_f, tmp_i, lo, inv_cell, ncell, heat[0] > 0.0,
            )
            if row >= 0:
                # a NaN velocity reaches the position in this drift, before any scan
                if not (_finite(pos[row, 0]) and _finite(pos[row, 1]) and _finite(pos[row, 2])):
                    return t, steps, NON_FINITE, row
                return t, steps, LEFT_DOMAIN, row
        # (Numba cannot take a conditional expression inside a long argument list)
        with_gradient = gradient_always or last
        largest = evaluate_rates(
            pos, vel, rho, mass, kind, to_surface, acc, drho, p, vvisc, stress, stress_t, eta, shear_rate,
            temp, fixed_temp, dtemp, tghost, nbr, nbr_f, nbr_n, cell_of, cell_start, fluid_before, lo, inv_cell, ncell,
            periodic, length, run_first, run_last, run_shift, run_count,
            h, grad_sigma, kid, dim, law, law_params, thermal, heat, rho0, c0, gravity,
            scheme, alpha, diffusion, with_gradient, dt,
        )
        dt_stats[4] = largest
        if largest > nbr.shape[1]:
            return t, steps, NEIGHBOUR_CAPACITY, -1
        kick(vel, acc, kind, 0.5 * dt)
        t = t_target if last else t + dt
        steps += 1
        vmax, amax, emax, dmax, bad = scan_fluid(pos, vel, acc, rho, eta, kind, rho0, thermal[0] != 0.0)
        if bad > 0 or dmax > max_dev or vmax > c0:
            row, status = find_offender(pos, vel, acc, rho, eta, kind, rho0, max_dev, c0)
            return t, steps, status, row
    return t, steps, REACHED_TARGET, -1
