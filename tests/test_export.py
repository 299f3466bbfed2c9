"""`sphflow export RUN.nc --vtk`: the series read back by VTK's own XML reader (the one
ParaView uses for .vtu) and checked against the NetCDF, frame by frame."""

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import vtkmodules.vtkIOXML as vtk_xml  # the vtk wheel, a test extra: VTK's own reader, not meshio's
from vtkmodules.util.numpy_support import vtk_to_numpy

import sphflow
from sphflow.export import export_vtk


def _read_vtu(path):
    reader = vtk_xml.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    grid = reader.GetOutput()
    data = grid.GetPointData()
    arrays = {data.GetArrayName(i): vtk_to_numpy(data.GetArray(i)) for i in range(data.GetNumberOfArrays())}
    return vtk_to_numpy(grid.GetPoints().GetData()), arrays, grid


def _series(pvd):
    root = ET.parse(pvd).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), pvd.parent / d.get("file")) for d in root.iter("DataSet")]


def _check_against_netcdf(ds, series, frames):
    per_particle = [v for v in ds.data_vars if ds[v].dims == ("time", "particle")]
    assert [t for t, _ in series] == [float(ds.time.values[k]) for k in frames]
    for (_, file), k in zip(series, frames):
        points, arrays, grid = _read_vtu(file)
        assert grid.GetNumberOfPoints() == ds.sizes["particle"] and grid.GetNumberOfCells() == ds.sizes["particle"]
        assert grid.GetCellType(0) == 1  # VTK_VERTEX: one cell per particle, so ParaView draws them
        for a, c in enumerate("xyz"):
            np.testing.assert_array_equal(points[:, a], ds[c].values[k] if c in ds else 0.0)
        for name in per_particle:
            if name not in "xyz":
                np.testing.assert_array_equal(arrays[name], ds[name].values[k], err_msg=name)
        np.testing.assert_array_equal(arrays["velocity"][:, 0], ds.vx.values[k])
        np.testing.assert_array_equal(arrays["kind"], ds.kind.values)
        np.testing.assert_array_equal(arrays["mass"], ds.mass.values)
        np.testing.assert_array_equal(arrays["particle"], ds.particle.values)


def test_dam_break_series_from_the_command_line(tmp_path):
    nc = tmp_path / "dam.nc"
    ds = sphflow.run(sphflow.scenes.dam_break(column_width=0.05715, dx=0.05715 / 10, t_end=0.05,
                                              output_interval=0.01), output=nc)
    out = subprocess.run([sys.executable, "-m", "sphflow", "export", str(nc), "--vtk", "-o", str(tmp_path / "vtk")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    series = _series(tmp_path / "vtk" / "dam.pvd")
    assert len(series) == ds.sizes["time"] == 6
    _check_against_netcdf(ds, series, range(6))
    # the fluid has moved: the file of the last frame is not the first one's
    assert not np.array_equal(_read_vtu(series[-1][1])[0], _read_vtu(series[0][1])[0])


def test_3d_series_every_other_frame_and_the_default_folder(tmp_path):
    nc = tmp_path / "tank.nc"
    ds = sphflow.run(sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.005, dim=3, t_end=0.02,
                                                output_interval=0.005), output=nc)
    paths = export_vtk(nc, every=2)
    assert paths["index"] == tmp_path / "tank-vtk" / "tank.pvd"
    series = _series(paths["index"])
    _check_against_netcdf(ds, series, [0, 2, 4])


def test_export_refuses_bad_input(tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "sphflow", "export", *args], capture_output=True, text=True,
                              timeout=300)

    out = cli(str(tmp_path / "none.nc"), "--vtk")
    assert out.returncode == 2 and "no trajectory at" in out.stderr
    out = cli(str(tmp_path / "none.nc"))
    assert out.returncode == 2 and "--vtk" in out.stderr
    with pytest.raises(ValueError, match="every: at least 1"):
        export_vtk(tmp_path / "none.nc", every=0)
