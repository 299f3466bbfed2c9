"""The seed's applications: tilted walls, melting objects and debris flows, in 2D and 3D.

Small scenes and short times; the full-size runs (a 3D melting object of about 10,000
particles, the 2D debris flow) are in the README and the closing notes.
"""

import math

import numpy as np
import pytest

import sphflow
from sphflow import scenes
from sphflow.analysis import debris_front, melt_progress
from sphflow.derived import derive
from sphflow.particles import build_particles
from sphflow.engine.rheology import LAWS, thermal_parameters, viscosity_at
from sphflow.fields import FLUID, fluid_mask


def _rotate(points, degrees):
    a = math.radians(degrees)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) @ points


def _tilted(s, degrees, floor_extra):
    """The same scene turned rigidly by ``degrees``, gravity with it; the floor is made
    ``floor_extra`` thicker since the box domain now has open space under it."""
    d = s.model_dump()
    for b in d["walls"]:
        b["lo"][1] -= floor_extra
    for b in d["fluid"] + d["walls"]:
        lo = np.array(b["lo"])
        b["lo"], b["hi"], b["tilt"] = list(_rotate(lo, degrees)), list(_rotate(lo, degrees) + np.array(b["hi"]) - lo), degrees
    d["gravity"] = list(_rotate(np.array(s.gravity), degrees))
    d["domain"] = {"lo": [-1.0, -1.0], "hi": [1.0, 1.0]}
    return sphflow.Scenario.model_validate(d)


def _closest_pair(pts):
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return d.min()


@pytest.mark.parametrize("tilt", [0.0, -30.0])
def test_overlapping_blocks_never_stack_particles(tilt):
    """Blocks overlapping with offset lattices, tilted or not, or across tilts, keep one
    particle per site: no two closer than half a spacing."""
    dx = 0.01
    s = sphflow.Scenario(
        dim=2, domain={"lo": [-1, -1], "hi": [1, 1]}, dx=dx, t_end=0.1,
        fluid=[{"lo": [0.1, 0.1], "hi": [0.3, 0.3], "tilt": tilt}, {"lo": [0.2003, 0.1], "hi": [0.4, 0.3], "tilt": tilt},
               {"lo": [0.15, 0.15], "hi": [0.35, 0.25], "tilt": 10.0}],
        walls=[{"lo": [0.0, 0.0], "hi": [0.5, 0.1], "tilt": tilt}, {"lo": [0.0042, 0.05], "hi": [0.5, 0.1], "tilt": tilt},
               {"lo": [0.1, -0.1], "hi": [0.3, 0.05], "tilt": 5.0}],
    )
    st = build_particles(s, derive(s))
    assert _closest_pair(st.pos[st.kind == FLUID]) > 0.5 * dx
    assert _closest_pair(st.pos[st.kind != FLUID]) > 0.4 * dx  # across tilts the lattices meet at an angle


def test_tilted_slump_matches_the_upright_one():
    """A slump turned by 30 degrees, gravity too, is the same flow: tilted wall and fluid
    lattices, their surface offsets and the hydrostatic start are frame independent.
    Measured at H/dx = 20 over 0.3 s: deposit height 0.05072 against 0.05071 m and
    half-width 0.1257 against 0.1258 m; here H/dx = 10 (the neighbour cells are not
    turned, so the sums differ in round-off and the runs drift apart slowly)."""
    upright = scenes.slump(dx=0.01, t_end=0.3)
    results = []
    for s, degrees in ((upright, 0.0), (_tilted(upright, -30.0, 0.03), -30.0)):
        ds = sphflow.run(s)
        f = fluid_mask(ds)
        q = _rotate(np.stack([ds.x.values[-1, f], ds.y.values[-1, f]]), -degrees)
        results.append((q[1].max(), q[0].max() - q[0].min()))
    (h0, w0), (h1, w1) = results
    assert h1 == pytest.approx(h0, rel=0.01) and w1 == pytest.approx(w0, rel=0.01)
    assert h0 < 0.095  # it did slump: the comparison is of a flow, not of a column at rest


def test_melting_object_melts_spreads_and_the_heat_switch_matters():
    hot = sphflow.run(scenes.melting(dx=0.01, t_end=0.5))
    progress = melt_progress(hot)
    assert progress.above_liquidus[0] == 0 and progress.above_liquidus[-1] > 0.9
    assert progress.height[-1] < 0.6 * progress.height[0]  # it sank as it melted
    assert progress.spread[-1] > 1.5 * progress.spread[0]  # and spread over the plate
    assert hot.attrs["steps_limited_by_viscous"] > 0  # the cold solid's plateau viscosity set the step
    cold = sphflow.run(scenes.melting(dx=0.01, t_end=0.5, heat=False))
    assert "temperature" not in cold
    f = fluid_mask(cold)
    # without heat it stays at J_solid = 300: below its yield stress it only creeps at the
    # plateau viscosity (measured: 15 % lower after 0.5 s, five gravitational times, where
    # the heated one lost more than 40 %)
    assert cold.y.values[-1, f].max() > 0.8 * cold.y.values[0, f].max()


@pytest.mark.parametrize("shape", ["box", "cylinder", "sphere"])
def test_melting_scene_shapes_in_3d(shape):
    # one thread: the serial build (the box's 5,156 particles would take the parallel one, whose heat
    # path tests/test_build.py checks in the second tier)
    s = scenes.melting(shape=shape, dim=3, dx=0.0125, t_end=0.002, threads=1)
    st = build_particles(s, derive(s))
    fluid = st.kind == FLUID
    volume = {"box": 0.1**3, "cylinder": math.pi * 0.05**2 * 0.1, "sphere": 4 / 3 * math.pi * 0.05**3}[shape]
    assert fluid.sum() * 0.0125**3 == pytest.approx(volume, rel=0.12)
    ds = sphflow.run(s)
    assert ds.attrs["status"] == "succeeded" and "temperature" in ds


def test_melting_a_users_mesh(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    path = tmp_path / "torus.stl"
    trimesh.creation.torus(major_radius=1.0, minor_radius=0.4).export(path)
    s = scenes.melting(shape="mesh", mesh=str(path), dim=3, size=0.1, height=0.04, dx=0.005, t_end=0.002,
                       threads=1)  # the serial build, as in test_melting_scene_shapes_in_3d
    st = build_particles(s, derive(s))
    pts = st.pos[st.kind == FLUID]
    # scaled to fit 0.1 across: the torus's hole (radius 0.6/1.4 of the half-size) is empty
    r = np.hypot(pts[:, 0], pts[:, 1])
    assert r.min() > 0.6 / 1.4 * 0.05 - 0.005 and r.max() < 0.05 + 1e-9
    volume = 2 * math.pi**2 * 1.0 * 0.4**2 * (0.05 / 1.4) ** 3
    assert len(pts) * 0.005**3 == pytest.approx(volume, rel=0.1)
    assert sphflow.run(s).attrs["status"] == "succeeded"
    with pytest.raises(ValueError, match="needs mesh="):
        scenes.melting(shape="mesh", dim=3)


def test_debris_flow_runs_out_past_the_toe():
    s = scenes.debris_flow(slope_length=0.4, floor_length=0.8, dx=0.0125, t_end=1.0, obstacle=True,
                           obstacle_position=0.3)
    ds = sphflow.run(s)
    front = debris_front(ds)
    assert front.front_x[0] < 0 < front.runout[-1]  # started on the slope, ran past the toe
    assert float(front.front_speed.max()) > 0.3
    # the front never outruns a frictionless slide from rest down the whole slope
    drop = 0.4 * math.sin(math.radians(30)) + 0.1
    assert float(front.front_speed.max()) < math.sqrt(2 * 9.81 * drop)
    # no fluid got into the obstacle or the ground (particles sliding along a face may come
    # closer than the usual half spacing, so the bound is half a spacing inside)
    f = fluid_mask(ds)
    x, y = ds.x.values[:, f], ds.y.values[:, f]
    ob, half = s.walls[-1], 0.5 * s.dx
    inside = (x > ob.lo[0] + half) & (x < ob.hi[0] - half) & (y < ob.hi[1] - half)
    assert not inside.any()
    assert y.min() > -0.5 * s.dx
    # every wall layer the fluid can reach has its surface on the fluid's side
    st = build_particles(s, derive(s))
    wall = st.kind != FLUID
    th = math.radians(30)
    floor = wall & (st.pos[:, 0] > 0.05) & (st.pos[:, 0] < 0.25) & (st.pos[:, 1] > -3 * s.dx)
    assert (st.to_surface[floor, 1] > 0).all()
    on_slope = wall & (st.pos[:, 0] < -0.05) & (st.pos[:, 0] > -0.3)
    depth = -(st.pos[:, 0] * math.sin(th) + st.pos[:, 1] * math.cos(th))  # below the slope's surface
    near = on_slope & (depth > 0) & (depth < 3 * s.dx)  # the slope's top layers, not the back wall
    normal = st.to_surface[near, 0] * math.sin(th) + st.to_surface[near, 1] * math.cos(th)
    assert (normal > 0).all()


def test_lava_flow_cools_and_stiffens():
    s = scenes.debris_flow(slope_length=0.4, floor_length=0.8, dx=0.0125, t_end=0.3, heat=True,
                           ambient_exchange=2000.0)
    ds = sphflow.run(s)
    f = fluid_mask(ds)
    temp = ds.temperature.values[:, f]
    assert temp[0].min() == 1400.0 and temp[-1].mean() < 1300.0
    # cooled by the ground at 300 K, never below it (the maximum principle)
    assert 300.0 <= temp[-1].min() < 1000.0
    # each particle's viscosity is its law at its own temperature and shear rate, J(T)
    # between J = 300 (melt) and 1000 (below the solidus): re-evaluated as it cools (the
    # frame's temperature is one step newer than the viscosity, hence the tolerance)
    law = LAWS["mendes_dutra"].law_id
    params = np.array(s.material.rheology.law_parameters())
    thermal = thermal_parameters(s.material)
    eta = ds.viscosity.values[-1, f]
    expected = [viscosity_at(law, params, thermal, t, g) for t, g in zip(temp[-1], ds.shear_rate.values[-1, f])]
    np.testing.assert_allclose(eta, expected, rtol=1e-2)
    plateau = np.array([viscosity_at(law, params, thermal, t, 0.0) for t in temp[-1]])
    # the cooled base has reached J_solid = 1000, the hot core is still at the law's J = 300
    assert plateau.max() / plateau.min() == pytest.approx(1001 / 301, rel=1e-6)


def test_debris_flow_in_3d_builds_a_flume():
    s = scenes.debris_flow(dim=3, dx=0.025, slope_length=0.4, floor_length=0.4, t_end=0.01, threads=1)
    st = build_particles(s, derive(s))
    assert len(s.walls) == 8  # slope, back, floor, end and two side walls on slope and floor
    fluid = st.pos[st.kind == FLUID]
    assert fluid[:, 1].min() > 0 and fluid[:, 1].max() < 0.2
    # the 3D tilt turns x into the vertical z: the mass lies on the slope, a layer
    # 0.1 m deep measured along the slope's normal, starting with its layer pressure
    th = math.radians(30)
    above = fluid[:, 0] * math.sin(th) + fluid[:, 2] * math.cos(th)
    assert above.min() == pytest.approx(0.5 * s.dx, abs=1e-9) and above.max() == pytest.approx(0.1 - 0.5 * s.dx, abs=1e-9)
    p = (st.rho[st.kind == FLUID] - s.material.rho0) * derive(s).sound_speed**2
    layer = s.material.rho0 * 9.81 * math.cos(th) * (0.1 - above)
    np.testing.assert_allclose(p, layer, rtol=1e-9, atol=1e-6)
    assert sphflow.run(s).attrs["status"] == "succeeded"
