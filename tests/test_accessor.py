"""The ``ds.sph`` accessor on real runs: selections, the frame table, energies, front and
height, the yielded region, Shepard interpolation and the frame plot."""

import math

import numpy as np
import pytest
import xarray as xr

import sphflow
from sphflow.analytic import poiseuille_startup

A = 0.05715  # Martin & Moyce's column width [m]
G = 9.81
RHO0 = 1000.0


@pytest.fixture(scope="module")
def dam(tmp_path_factory):
    """The default dam break at dx = a / 10 (400 fluid particles), frames every 0.01 s."""
    path = tmp_path_factory.mktemp("accessor") / "dam.nc"
    s = sphflow.scenes.dam_break(column_width=A, dx=A / 10, output_interval=0.01)
    return sphflow.run(s, output=path), s


@pytest.fixture(scope="module")
def slump(tmp_path_factory):
    """A Bingham column at t* = tau0 / (rho g H) = 0.1, run until it stops."""
    h = 0.1
    rheology = {"model": "bingham", "tau0": 0.1 * RHO0 * G * h,
                "plastic_viscosity": 0.01 * RHO0 * math.sqrt(G * h) * h, "m": 100 * math.sqrt(h / G)}
    s = sphflow.scenes.slump(column_width=h, column_height=h, dx=h / 10, rheology=rheology, output_interval=0.02)
    return sphflow.run(s, output=tmp_path_factory.mktemp("accessor") / "slump.nc"), s


def test_registered_on_import_and_masks_follow_the_flag_meanings(dam):
    ds, s = dam
    assert isinstance(ds.sph, sphflow.accessor.SPHAccessor)
    fluid, wall = ds.sph.fluid.values, ds.sph.wall.values
    assert fluid.sum() == ds.attrs["particles_fluid"] and wall.sum() == ds.attrs["particles_wall"]
    assert not (fluid & wall).any()
    assert ds.sph.select("wall").sizes["particle"] == ds.attrs["particles_wall"]
    # a file whose codes are the other way round: the meanings decide, not the numbers
    swapped = ds.copy()
    swapped["kind"] = xr.DataArray(1 - ds.kind.values, dims="particle",
                                   attrs={"flag_values": np.array([0, 1], "i1"), "flag_meanings": "wall fluid"})
    assert np.array_equal(swapped.sph.fluid.values, fluid)
    with pytest.raises(ValueError, match="kind 'lava': this trajectory's particle kinds are fluid, wall"):
        ds.sph.mask("lava")


def test_frame_table(dam):
    ds, _ = dam
    table = ds.sph.frame(time=0.1)
    k = int(np.argmin(np.abs(ds.time.values - 0.1)))
    assert table.attrs["time"] == pytest.approx(0.1)
    assert len(table) == ds.sizes["particle"] and table.index.name == "particle"
    for name in ("x", "y", "vx", "pressure", "viscosity"):
        assert np.array_equal(table[name].to_numpy(), ds[name].values[k]), name
    assert np.allclose(table.speed, np.hypot(ds.vx.values[k], ds.vy.values[k]), rtol=1e-14)
    assert list(table.kind.cat.categories) == ["fluid", "wall"]
    assert (table.kind == "fluid").sum() == ds.attrs["particles_fluid"]
    with pytest.raises(IndexError, match="frame 99: this trajectory has"):
        ds.sph.frame(99)


def test_energy(dam):
    """E_p at t = 0 is the column's ``rho g a H^2 / 2`` (the fluid starts on the lattice, cell
    centres, mass rho0 dx^2); E_k is the engine's own record; a dam break only loses energy
    (viscous and artificial dissipation; the elastic energy of weak compressibility is not
    counted, so a 0.2 % rise is allowed)."""
    ds, s = dam
    e = ds.sph.energy()
    height = 2 * A
    assert float(e.potential[0]) == pytest.approx(RHO0 * G * A * height**2 / 2, rel=1e-9)
    assert np.allclose(e.kinetic.values, ds.kinetic_energy.values, rtol=1e-9, atol=1e-12)
    assert e.kinetic.attrs["units"] == "J m-1"
    assert np.all(e.mechanical.values <= e.mechanical.values[0] * (1 + 2e-3))
    # the surge has turned potential energy into motion by the time the front hits the far wall
    assert float(e.potential[0] - e.potential[-1]) > 0.1 * float(e.potential[0])
    assert float(e.kinetic.max()) > 0.5 * float(e.potential[0] - e.potential[-1])


def test_front_and_height(dam):
    ds, s = dam
    dx = s.dx
    front, top = ds.sph.front(), ds.sph.height(within=(0.0, dx))
    assert float(front[0]) == pytest.approx(A - dx / 2, rel=1e-12)
    assert float(top[0]) == pytest.approx(2 * A - dx / 2, rel=1e-12)
    # the front advances and the column at the back wall falls, frame by frame until the far wall
    before_wall = front.values < 5 * A - dx
    assert np.all(np.diff(front.values[before_wall]) > 0)
    assert np.all(np.diff(top.values[before_wall]) < 0)
    with pytest.raises(ValueError, match="axis 'z': choose one of x, y"):
        ds.sph.front("z")
    with pytest.raises(ValueError, match="within: \\(lo, hi\\) with lo < hi"):
        ds.sph.height(within=(0.1, 0.0))


def test_yielded_region_of_a_slump(slump):
    """Just after release the column yields where the stress difference ``rho g (H - y)``
    exceeds 2 tau0 (plane strain, Pashias et al. 1996): below ``H - 2 tau0 / (rho g) = 0.8 H``
    at t* = 0.1, under an unyielded plug; measured at t = 0.02 s: 80 % yielded, bound one
    spacing (0.1 H). At rest nothing is yielded. Walls never are."""
    ds, s = slump
    y = ds.sph.yielded()
    assert y.dims == ("time", "particle") and not y.values[:, ds.sph.wall.values].any()
    tau0 = s.material.rheology.tau0
    f = ds.sph.fluid.values
    assert np.array_equal(y.values[:, f], ds.stress_intensity.values[:, f] > tau0)
    h, dx = 0.1, s.dx
    surface = h - 2 * tau0 / (RHO0 * G)
    fraction = ds.sph.yielded_fraction()
    assert float(fraction[1]) == pytest.approx(surface / h, abs=dx / h)
    start = ds.y.values[0]  # where each particle started
    assert start[y.values[1] & f].max() < surface + dx
    assert start[~y.values[1] & f].min() > surface - dx
    assert ds.attrs["stopped_at_rest_s"] > 0 and float(fraction[-1]) < 0.05


def test_yielded_needs_a_yield_stress(dam):
    with pytest.raises(ValueError, match="needs a yield-stress law; this run's rheology is 'newtonian'"):
        dam[0].sph.yielded()


def test_interpolation_reproduces_a_constant_and_is_nan_out_of_reach(dam):
    """Shepard's normalisation makes a constant exact, at the free surface too."""
    ds, s = dam
    one = ds.assign(one=xr.ones_like(ds.x))
    grid = one.sph.to_grid("one", x=np.linspace(-0.01, 0.3, 63), y=np.linspace(-0.01, 0.2, 43), frame=5)
    assert grid.dims == ("y", "x") and grid.shape == (43, 63)
    inside = np.isfinite(grid.values)
    assert inside.sum() > 100
    np.testing.assert_allclose(grid.values[inside], 1.0, rtol=1e-12)
    # beyond h of every fluid particle: no value
    h = ds.attrs["derived_h"]
    f = ds.sph.fluid.values
    px, py = ds.x.values[5, f], ds.y.values[5, f]
    gx, gy = np.meshgrid(grid.x.values, grid.y.values)
    nearest = np.sqrt((gx[..., None] - px) ** 2 + (gy[..., None] - py) ** 2).min(axis=-1)
    assert np.array_equal(inside, nearest < h)


def test_interpolation_across_a_channel_matches_the_startup_profile(tmp_nc):
    """Poiseuille start-up (Morris et al. 1997): vx along a line across the channel at t = 0.4 s,
    more than h from the walls (where the fluid's kernel is cut by the wall), within 1 % of the
    peak (the run itself is within 0.5 % in L2; measured 0.48 %). The channel is periodic along
    x: a field periodic in x interpolates to the same value at both ends of the period (the
    images across the seam complete the kernel; without them the two ends differ by 2.5 %)."""
    width, force, nu = 1e-3, 1e-4, 1e-6
    s = sphflow.scenes.poiseuille(width=width, dx=width / 20, body_force=force, t_end=0.4, output_interval=0.2)
    ds = sphflow.run(s, output=tmp_nc)
    h = ds.attrs["derived_h"]
    lo, hi = s.domain.lo[0], s.domain.hi[0]
    line = ds.sph.along("vx", (0.5 * (lo + hi), 0.0), (0.5 * (lo + hi), width), n=41)
    ref = poiseuille_startup(line.y.values, float(ds.time[-1]), width, force, nu)
    inner = (line.y.values > h) & (line.y.values < width - h)
    assert np.abs(line.values - ref)[inner].max() < 0.01 * ref.max()
    wave = ds.assign(wave=np.cos(2 * np.pi * (ds.x - lo) / (hi - lo)))
    ends = [wave.sph.along("wave", (x, 2 * h), (x, width - 2 * h), n=5).values for x in (lo, hi)]
    np.testing.assert_allclose(ends[0], ends[1], rtol=1e-9)
    quarter = wave.sph.along("wave", (lo + 0.25 * (hi - lo), 2 * h), (lo + 0.25 * (hi - lo), width - 2 * h), n=5)
    assert np.abs(quarter.values).max() < 1e-2 * ends[0].min()


def test_interpolation_3d_hydrostatic_pressure(tmp_nc):
    """A 3D tank at rest: pressure on a grid through its middle against rho0 g (H - z), more
    than h from the floor and the surface, within 3 % of rho0 g H."""
    depth, width = 0.04, 0.04
    ds = sphflow.run(sphflow.scenes.hydrostatic(depth=depth, width=width, dx=0.004, dim=3, t_end=0.05,
                                                output_interval=0.05), output=tmp_nc)
    h = ds.attrs["derived_h"]
    z = np.linspace(h, depth - h, 5)
    grid = ds.sph.to_grid("pressure", x=[width / 2], y=[width / 2 - 0.002, width / 2 + 0.002], z=z)
    assert grid.dims == ("z", "y", "x") and grid.shape == (5, 2, 1)
    ref = RHO0 * G * (depth - z)
    assert np.abs(grid.values[:, :, 0] - ref[:, None]).max() < 0.03 * RHO0 * G * depth
    with pytest.raises(ValueError, match="z: needed for a 3D run"):
        ds.sph.to_grid("pressure", x=[0.0], y=[0.0])


def test_interpolation_refuses_bad_input(dam):
    ds, _ = dam
    with pytest.raises(ValueError, match="points: an array of shape \\(p, 2\\)"):
        ds.sph.interpolate("vx", [[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="z: this is a 2D run"):
        ds.sph.to_grid("vx", x=[0.0], y=[0.0], z=[0.0])
    with pytest.raises(ValueError, match="field 'colour' is not in this trajectory"):
        ds.sph.along("colour", (0, 0), (0.1, 0))
    with pytest.raises(ValueError, match="n: at least 2 points"):
        ds.sph.along("vx", (0, 0), (0.1, 0), n=1)


def test_plot_colours_the_fluid_by_the_field(dam):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    ds, _ = dam
    fig = Figure()
    ax = ds.sph.plot("pressure", frame=3, ax=fig.add_subplot())
    f = ds.sph.fluid.values
    coloured = [c for c in ax.collections if c.get_array() is not None]
    assert len(coloured) == 1
    np.testing.assert_array_equal(coloured[0].get_array(), ds.pressure.values[3, f])
    assert "t = 0.03 s" in ax.get_title()
