"""A trajectory as a ParaView time series (``sphflow export RUN.nc --vtk``).

    sphflow export runs/dam.nc --vtk -o runs/dam-vtk
    paths = sphflow.export.export_vtk("runs/dam.nc", "runs/dam-vtk")

One VTK XML unstructured-grid file per frame (``<name>_NNNN.vtu``: the particles as
vertex cells, z = 0 in 2D), with every per-particle variable of the file as point data
(``vx``, ``density``, ... and ``velocity`` as one 3-vector for glyphs), the ``kind``
flag with the NetCDF's codes (0 fluid, 1 wall: a VTK array has no ``flag_meanings``),
``mass`` and ``particle`` (the id). ``<name>.pvd`` lists the frames with their simulated times, so
ParaView's time controls step through the run. The ``.vtu`` files are written by meshio
(binary, zlib-compressed); the ``.pvd`` index by hand (meshio has no writer for it).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from sphflow.accessor import VELOCITY
from sphflow.trajectory import open_run


def export_vtk(path: str | Path, out_dir: str | Path | None = None, *, every: int = 1) -> dict[str, Path | list[Path]]:
    """Write ``<name>_NNNN.vtu`` for every ``every``-th frame and ``<name>.pvd`` into ``out_dir``
    (default: ``<RUN>-vtk`` beside the trajectory); returns ``{"frames": [...], "index": pvd}``."""
    import meshio

    if every < 1:
        raise ValueError(f"every: at least 1, got {every}")
    path = Path(path)
    ds = open_run(path)
    out = Path(out_dir) if out_dir is not None else path.with_name(f"{path.stem}-vtk")
    out.mkdir(parents=True, exist_ok=True)
    n = ds.sizes["particle"]
    per_frame = [v for v in ds.data_vars if ds[v].dims == ("time", "particle") and v not in ("x", "y", "z")]
    cells = [("vertex", np.arange(n, dtype=np.int64)[:, None])]
    constant = {"kind": ds.kind.values.astype(np.int8), "mass": ds.mass.values,
                "particle": ds.particle.values.astype(np.int64)}
    frames = []
    collection = ET.Element("Collection")
    for k in range(0, ds.sizes["time"], every):
        one = ds.isel(time=k)
        points = np.zeros((n, 3))
        for a, c in enumerate(("x", "y", "z")):
            if c in ds:
                points[:, a] = one[c].values
        data = {v: one[v].values for v in per_frame}
        if any(c in ds for c in VELOCITY):
            data["velocity"] = np.stack([one[c].values if c in ds else np.zeros(n) for c in VELOCITY], axis=1)
        data.update(constant)
        file = out / f"{path.stem}_{k:04d}.vtu"
        meshio.Mesh(points, cells, point_data=data).write(file, file_format="vtu")
        frames.append(file)
        ET.SubElement(collection, "DataSet", timestep=repr(float(one.time.values)), group="", part="0",
                      file=file.name)
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    root.append(collection)
    ET.indent(root)
    index = out / f"{path.stem}.pvd"
    ET.ElementTree(root).write(index, xml_declaration=True, encoding="utf-8")
    return {"frames": frames, "index": index}
