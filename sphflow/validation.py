"""Error measures of the validation cases, shared by the tests and the benchmarks.

Each takes a trajectory (``xarray.Dataset`` from :func:`sphflow.run`) and the case's
parameters and returns a relative error against the reference named in its docstring.
Selections and measures come from the trajectory's ``ds.sph`` accessor (:mod:`sphflow.accessor`).
"""

from __future__ import annotations

import math

import numpy as np

from sphflow.analytic import (channel_profile, couette_startup, martin_moyce_front, martin_moyce_height,
                              poiseuille_startup)


def relative_l2(u, u_ref) -> float:
    """``||u - u_ref|| / ||u_ref||`` over the particles."""
    return float(np.sqrt(np.sum((u - u_ref) ** 2) / np.sum(u_ref**2)))


def poiseuille_error(ds, width: float, body_force: float, nu: float, frame: int = -1) -> float:
    """Relative L2 of the fluid velocity against the start-up series (Morris et al. 1997)."""
    f = ds.sph.fluid.values
    t = float(ds.time[frame])
    return relative_l2(ds.vx.values[frame, f], poiseuille_startup(ds.y.values[frame, f], t, width, body_force, nu))


def couette_error(ds, width: float, wall_velocity: float, nu: float, frame: int = -1) -> float:
    """Relative L2 of the fluid velocity against the Couette start-up series."""
    f = ds.sph.fluid.values
    t = float(ds.time[frame])
    return relative_l2(ds.vx.values[frame, f], couette_startup(ds.y.values[frame, f], t, width, wall_velocity, nu))


def channel_error(ds, scenario, width: float, body_force: float) -> float:
    """Relative L2 of the steady channel profile of any law against the inverted flow curve."""
    f = ds.sph.fluid.values
    law = scenario.material.rheology
    y, u = ds.y.values[-1, f], ds.vx.values[-1, f]
    u_ref = channel_profile(y, width, body_force, scenario.material.rho0, law.model, law.law_parameters())
    return relative_l2(u, u_ref)


def hydrostatic_error(ds, depth: float, gravity: float = 9.81) -> float:
    """Largest rms pressure error over the frames after the first, relative to ``rho0 g H``."""
    f = ds.sph.fluid.values
    rho0 = ds.sph.scenario.material.rho0
    up = ds.sph.up
    scale = rho0 * gravity * depth
    errs = [np.sqrt(np.mean((ds.pressure.values[k, f] - rho0 * gravity * (depth - ds[up].values[k, f])) ** 2))
            for k in range(1, ds.sizes["time"])]
    return float(max(errs) / scale)


def dam_break_front_errors(ds, a: float, gravity: float = 9.81) -> tuple[np.ndarray, np.ndarray]:
    """Relative front error at Martin & Moyce's (1952) tabulated times ``T = t sqrt(2 g / a)``, and those times."""
    t_star = ds.time.values * math.sqrt(2 * gravity / a)
    front = ds.sph.front("x").values / a
    ref = martin_moyce_front()
    inside = ref[:, 0] <= t_star[-1]
    return np.interp(ref[inside, 0], t_star, front) / ref[inside, 1] - 1.0, ref[inside, 0]


def dam_break_height_errors(ds, a: float, dx: float, gravity: float = 9.81) -> tuple[np.ndarray, np.ndarray]:
    """Relative error of the column height at the back wall (the highest fluid within ``dx`` of it,
    plus half a spacing) at Martin & Moyce's (1952) tabulated times ``tau = t sqrt(g / a)``, and those times."""
    tau = ds.time.values * math.sqrt(gravity / a)
    height = (ds.sph.height(within=(0.0, dx)).values + 0.5 * dx) / (2 * a)
    ref = martin_moyce_height()
    inside = ref[:, 0] <= tau[-1]
    return np.interp(ref[inside, 0], tau, height) / ref[inside, 1] - 1.0, ref[inside, 0]


def pashias_slump(t_star: float) -> float:
    """Dimensionless slump ``s' = 1 - 2 t (1 - ln 2 t)``, ``t = tau0 / (rho g H)`` (Pashias et al. 1996).

    The column yields where the stress difference ``sigma_zz - sigma_xx`` reaches ``2 tau0``:
    Tresca's criterion, which is also the von Mises one in plane strain, so this is the
    relation of the 2D (plane-strain) column. For the axisymmetric cylinder use
    :func:`pashias_slump_cylinder`.
    """
    return 1.0 - 2.0 * t_star * (1.0 - math.log(2.0 * t_star))


def pashias_slump_cylinder(t_star: float) -> float:
    """Dimensionless slump of a cylinder with sphflow's yield measure: ``s' = 1 - sqrt(3) t (1 - ln(sqrt(3) t))``.

    The engine yields where ``|S| = sqrt(tr(S S) / 2)`` (``S = eta D``, ``D = grad v + grad v^T``)
    reaches ``tau0``: von Mises. Under the axisymmetric (uniaxial) stress of a slumping
    cylinder the deviator is ``(2, -1, -1) d / 3`` for a stress difference ``d``, so
    ``|S| = d / sqrt(3)`` and the column yields at ``d = sqrt(3) tau0``, not Pashias's
    Tresca ``2 tau0``; his derivation with ``sqrt(3)`` in place of 2 gives this relation.
    (In plane strain the deviator is ``(1, -1, 0) d / 2``, ``|S| = d / 2``: the two agree.)
    """
    k = math.sqrt(3.0) * t_star
    return 1.0 - k * (1.0 - math.log(k))


def slump_of(ds, height: float, dx: float) -> float:
    """Dimensionless slump of the last frame: 1 - deposit top / H (top = highest particle + dx/2)."""
    return 1.0 - (float(ds.sph.height()[-1]) + 0.5 * dx) / height
