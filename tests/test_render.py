"""`sphflow render`: frames, the animation and the diagnostics picture of real runs."""

import math

import pytest
from PIL import Image

import sphflow
from sphflow.cli import main
from sphflow.render import render


@pytest.fixture(scope="module")
def slump_2d(tmp_path_factory):
    path = tmp_path_factory.mktemp("render") / "slump.nc"
    h = 0.1
    rheology = {"model": "bingham", "tau0": 0.1 * 1000 * 9.81 * h,
                "plastic_viscosity": 0.01 * 1000 * math.sqrt(9.81 * h) * h, "m": 100 * math.sqrt(h / 9.81)}
    sphflow.run(sphflow.scenes.slump(column_width=h, column_height=h, dx=h / 8, rheology=rheology, t_end=0.2,
                                     output_interval=0.05), output=path)
    return path


def test_render_2d_yielded(slump_2d, tmp_path):
    paths = render(slump_2d, tmp_path / "out", field="yielded", fps=5)
    frames = sphflow.open_run(slump_2d).sizes["time"]
    assert len(paths["frames"]) == frames
    with Image.open(paths["animation"]) as gif:
        assert gif.n_frames == frames
    with Image.open(paths["diagnostics"]) as png:
        assert png.format == "PNG" and png.size[0] > 300


def test_render_3d_and_every(tmp_path):
    path = tmp_path / "tank.nc"
    sphflow.run(sphflow.scenes.hydrostatic(depth=0.03, width=0.03, dx=0.005, dim=3, t_end=0.02,
                                           output_interval=0.005), output=path)
    paths = render(path, tmp_path / "out", field="pressure", every=2)
    assert len(paths["frames"]) == 3  # frames 0, 2, 4 of 5
    with Image.open(paths["frames"][0]) as png:
        assert png.format == "PNG"


def test_render_refuses_what_the_run_lacks(slump_2d, tmp_path):
    with pytest.raises(ValueError, match="field 'temperature' is not in this trajectory"):
        render(slump_2d, tmp_path / "a", field="temperature")
    with pytest.raises(ValueError, match="choose one of"):
        render(slump_2d, tmp_path / "b", field="colour")
    assert main(["render", str(slump_2d), "-o", str(tmp_path / "c"), "--field", "nope"]) == 2
    assert main(["render", str(slump_2d), "-o", str(tmp_path / "d"), "--every", "2"]) == 0
    assert (tmp_path / "d" / "animation.gif").exists()


def test_diagnostics_time_step_panel(slump_2d):
    """The panel draws, for each frame interval (from the previous frame to this one), the mean
    step (solid) and the smallest step (dotted) at the recorded values, coloured by their
    limit; a file written before those records existed still gets the old per-frame ``dt``."""
    import numpy as np

    from sphflow.render import diagnostics_figure

    ds = sphflow.open_run(slump_2d)
    ax = diagnostics_figure(ds).axes[2]
    t = ds.time.values
    drawn = {}
    for c in ax.collections:
        style = "dotted" if c.get_linestyle()[0][1] is not None else "solid"
        for seg in c.get_segments():
            drawn[(style, round(seg[1, 0] / t[-1] * (len(t) - 1)))] = seg
    assert len(drawn) == 2 * (len(t) - 1)  # frame 0 has no interval
    for k in range(1, len(t)):
        for style, values in (("solid", ds.dt_mean.values), ("dotted", ds.dt_min.values)):
            seg = drawn[(style, k)]
            np.testing.assert_allclose(seg[:, 0], [t[k - 1], t[k]])
            np.testing.assert_allclose(seg[:, 1], values[k])
    assert ax.get_yscale() == "log"
    old = ds.drop_vars(["dt_min", "dt_min_limit", "dt_mean"])
    lines = diagnostics_figure(old).axes[2].get_lines()
    assert sum(len(line.get_xdata()) for line in lines) == len(t) - 1
