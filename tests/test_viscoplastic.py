"""Viscoplastic channel flows against the inverted flow curve, with the plug.

Body-force-driven flow between walls at y = 0 and y = W = 1 mm, wall stress 2.5 tau0: the
stress is exactly ``rho F |y - W/2|`` in the steady state whatever the law, so the
plug (stress below tau0) has half-width ``tau0 / (rho F) = 0.2 W`` and the velocity
follows by integrating the inverted flow curve (``sphflow.analytic.channel_profile``).

The poiseuille scene's yield-stress defaults (the kernel correction with the pair viscosity at
the pair's shear rate). Measured (2026-12-24), centreline / flow rate / L2, 20 particles across
(default run): Bingham (Papanastasiou m = 50 s) -0.30 / -0.19 / 0.23 %, Herschel-Bulkley
(n = 0.5, m = 20 s) -0.16 / +0.02 / 0.27 %: bound 0.45 %. 40 across (slow run): Bingham
-0.077 / -0.050 / 0.060 %, Herschel-Bulkley -0.115 / -0.094 / 0.112 %, Mendes-Dutra J = 1,
n = 0.5 -0.077 / -0.060 / 0.077 %, J = 10, n = 0.5 -0.22 / -0.17 / 0.20 %, J = 10, n = 1
-0.092 / -0.053 / 0.069 %, J = 3, n = 0.2 -0.34 / -0.21 / 0.43 % (the stress grows like
g^0.2 once yielded, so a stress error becomes a velocity error about 1/n = 5 times larger).
Every bound is 1.5 times the largest of the three measured figures, rounded up: a change of
lattice phase or round-off moves them by well under that (the J = 10 channel's samples move
by +-0.3 % of the error), a broken operator by far more (before the pair shear rate these were
1-29 %). The plug edge is where the stress intensity written to the trajectory crosses tau0:
the particle rows lie at (k + 1/2) dx from the centre, so "within one dx" is the resolution limit.
"""

import numpy as np
import pytest

import sphflow
from sphflow.analytic import channel_profile

from conftest import fluid_rows, relative_l2

WIDTH = 1e-3
RHO0 = 1000.0
TAU0 = 1e-3
BODY_FORCE = 2 * 2.5 * TAU0 / (RHO0 * WIDTH)
GAMMA_S = 0.1  # shear-rate scale of the Mendes-Dutra cases [1/s]

BINGHAM = {"model": "bingham", "tau0": TAU0, "plastic_viscosity": 0.01, "m": 50.0}
HERSCHEL_BULKLEY = {"model": "herschel_bulkley", "tau0": TAU0, "K": TAU0 / GAMMA_S**0.5, "n": 0.5, "m": 20.0}


def mendes_dutra(j, n):
    return {"model": "mendes_dutra", "J": j, "n": n, "shear_rate_scale": GAMMA_S, "viscosity_scale": TAU0 / GAMMA_S}


def channel_errors(rheology, n_across, t_end):
    s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / n_across, body_force=BODY_FORCE, rheology=rheology,
                                  rho0=RHO0, t_end=t_end, output_interval=t_end / 2)
    ds = sphflow.run(s)
    f = fluid_rows(ds)
    y, u = ds.y.values[-1, f], ds.vx.values[-1, f]
    law = s.material.rheology
    u_ref = channel_profile(y, WIDTH, BODY_FORCE, RHO0, law.model, law.law_parameters())
    tau = ds.stress_intensity.values[-1, f]
    plug = np.abs(y - WIDTH / 2)[tau < TAU0]
    return {
        "centreline": u.max() / u_ref.max() - 1,
        "flow_rate": u.mean() / u_ref.mean() - 1,
        "l2": relative_l2(u, u_ref),
        "plug_half_width": plug.max() if plug.size else 0.0,
        "dx": s.dx,
    }


def _check(e, bound):
    assert abs(e["centreline"]) < bound, e
    assert abs(e["flow_rate"]) < bound, e
    assert e["l2"] < bound, e
    assert abs(e["plug_half_width"] - TAU0 / (RHO0 * BODY_FORCE)) <= e["dx"], e


@pytest.mark.parametrize("rheology,t_end", [(BINGHAM, 0.12), (HERSCHEL_BULKLEY, 0.15)], ids=["bingham", "herschel_bulkley"])
def test_yield_stress_channel_coarse(rheology, t_end):
    _check(channel_errors(rheology, 20, t_end), 0.0045)


@pytest.mark.slow
@pytest.mark.parametrize(
    "rheology,t_end,bound",
    [
        (BINGHAM, 0.15, 0.0012),
        (HERSCHEL_BULKLEY, 0.2, 0.0018),
        (mendes_dutra(1.0, 0.5), 0.4, 0.0012),
        (mendes_dutra(10.0, 0.5), 0.4, 0.0033),
        (mendes_dutra(10.0, 1.0), 0.4, 0.0014),
        (mendes_dutra(3.0, 0.2), 0.4, 0.0065),
    ],
    ids=["bingham", "herschel_bulkley", "md-J1-n0.5", "md-J10-n0.5", "md-J10-n1", "md-J3-n0.2"],
)
def test_yield_stress_channel_fine(rheology, t_end, bound):
    _check(channel_errors(rheology, 40, t_end), bound)


def test_mendes_dutra_forms_give_the_same_trajectory():
    """The jump-number form and the dimensional form with eta0 worked out by hand,
    eta0 = (J + 1) tau0 (K / tau0)^(1/n), give the same run to round-off."""
    j, n, tau0, k = 10.0, 0.5, TAU0, TAU0 / GAMMA_S**0.5
    eta0 = (j + 1.0) * tau0 * (k / tau0) ** (1.0 / n)
    runs = []
    for rheology in ({"model": "mendes_dutra", "J": j, "n": n, "tau0": tau0, "K": k},
                     {"model": "mendes_dutra", "tau0": tau0, "K": k, "n": n, "eta0": eta0}):
        s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 10, body_force=BODY_FORCE, rheology=rheology,
                                      rho0=RHO0, t_end=0.02, output_interval=0.01)
        runs.append(sphflow.run(s))
    a, b = runs
    assert a.attrs["steps"] == b.attrs["steps"]
    scale = np.abs(a.vx.values).max()
    assert scale > 0
    assert np.abs(a.vx.values - b.vx.values).max() <= 1e-10 * scale
    assert np.abs(a.viscosity.values - b.viscosity.values).max() <= 1e-10 * np.abs(a.viscosity.values).max()
