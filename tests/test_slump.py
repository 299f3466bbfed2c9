"""Viscoplastic slump: the stopped deposit against the yield-stress slump relation.

Pashias et al. (1996), the slump-test relation (also the slump regime of Roussel &
Coussot 2005): a column of height H and yield stress tau0 slumps by
``s' = 1 - 2 t (1 - ln 2 t)`` with ``t = tau0 / (rho g H)``. The same relation follows in
plane strain (the lower part yields where rho g z > 2 tau0 and widens in proportion),
so it holds for the 2D column and the 3D cylinder alike.

Measured with the default scheme (morris_full), Bingham with Papanastasiou time
100 sqrt(H/g), column as wide as high:

    2D, H/dx = 10: t = 0.1: s' = 0.450 (relation 0.478), t = 0.2: 0.126 (0.233)
    2D, H/dx = 20: t = 0.1: 0.468, t = 0.15: 0.317 (0.339), t = 0.2: 0.184
    3D cylinder, H/dx = 10: t = 0.2: 0.300

The deposit top is known to within half a spacing from the particle positions and the
yield surface that sets the slump is resolved to about one spacing; the SPH slump
approaches the relation as dx shrinks. Bound: 1.25 dx / H in s'. (The plain Morris term,
which drops div(eta grad v^T), gave s' = 0.418 at t = 0.2, H/dx = 20: far too weak.)
"""

import math

import numpy as np
import pytest

import sphflow

H = 0.1
G = 9.81
RHO0 = 1000.0


def pashias(t):
    return 1.0 - 2.0 * t * (1.0 - math.log(2.0 * t))


def slump(t_star, per_height, dim=2, **kw):
    ts = math.sqrt(H / G)
    rheology = {"model": "bingham", "tau0": t_star * RHO0 * G * H,
                "plastic_viscosity": 0.01 * RHO0 * math.sqrt(G * H) * H, "m": 100 * ts}
    s = sphflow.scenes.slump(column_width=H, column_height=H, dx=H / per_height, rheology=rheology, dim=dim, **kw)
    ds = sphflow.run(s)
    f = ds.kind.values == 0
    up = "z" if dim == 3 else "y"
    height = ds[up].values[-1, f].max() + 0.5 * s.dx
    return 1.0 - height / H, s, ds


def _check(t_star, per_height, dim=2, **kw):
    s_sph, s, ds = slump(t_star, per_height, dim, **kw)
    assert abs(s_sph - pashias(t_star)) <= 1.25 / per_height, (s_sph, pashias(t_star))
    # it stopped, and the run ended there, well before t_end
    assert ds.attrs["stopped_at_rest_s"] > 0
    assert float(ds.time[-1]) == pytest.approx(ds.attrs["stopped_at_rest_s"])
    assert float(ds.time[-1]) < 0.5 * s.t_end
    assert ds.max_speed.values[-1] < s.stop_speed


def test_slump_2d_coarse():
    _check(0.1, 10)


@pytest.mark.slow
@pytest.mark.parametrize("t_star", [0.1, 0.15, 0.2])
def test_slump_2d_three_yield_stresses(t_star):
    _check(t_star, 20)


@pytest.mark.slow
def test_slump_3d_cylinder():
    _check(0.2, 10, dim=3, floor_length=0.3)
