"""Bytes per frame of a trajectory by output_precision and output_compression (issue 35).

    python benchmarks/frame_size.py RUN.nc [--frame -1]

Takes one frame of an existing trajectory and writes it again with the run's writer
(:class:`sphflow.trajectory.TrajectoryWriter`) at each setting: float64 or float32, zlib level
0 (none), 1 or 4 with the byte shuffle, one chunk per frame. A float32 file's values are the
float64 run's rounded; from a float32 file the float64 rows hold those same values (so their
compression is the float32 data's, an upper bound for float64 data of a float64 run).
Prints a markdown table: bytes per frame (the file less the file written with no frames),
the write time of the frame, the ratio to float64 uncompressed.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import netCDF4
import numpy as np

from sphflow.trajectory import TrajectoryWriter

SETTINGS = (("f8", 0), ("f4", 0), ("f8", 1), ("f4", 1), ("f4", 4))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("trajectory")
    ap.add_argument("--frame", type=int, default=-1)
    args = ap.parse_args()
    with netCDF4.Dataset(args.trajectory) as nc:
        k = args.frame % len(nc.dimensions["time"])
        kind, mass = nc["kind"][:].data, nc["mass"][:].data
        dim = 3 if "z" in nc.variables else 2
        per_particle = [v for v in nc.variables if nc[v].dimensions == ("time", "particle")]
        frame = {v: np.asarray(nc[v][k].data, dtype=np.float64) for v in per_particle}
        scalars = {v: float(nc[v][k]) for v in nc.variables if nc[v].dimensions == ("time",)}
        fields = [f for f in ("velocity", "density", "pressure", "viscosity", "shear_rate", "stress_intensity",
                              "temperature", "vorticity") if _has(f, per_particle)]
    rows = []
    base = None
    with tempfile.TemporaryDirectory() as tmp:
        for precision, level in SETTINGS:
            empty, one = Path(tmp) / f"e{precision}{level}.nc", Path(tmp) / f"o{precision}{level}.nc"
            for path, frames in ((empty, 0), (one, 1)):
                w = TrajectoryWriter(path, dim=dim, fields=fields, kind=kind, mass=mass, attributes={},
                                     precision=precision, compression=level)
                t = time.perf_counter()
                w.append([{**scalars, **frame}] * frames)
                seconds = time.perf_counter() - t
            size = os.path.getsize(one) - os.path.getsize(empty)
            base = base or size
            rows.append((precision, level, size, seconds, size / base))
    n = len(kind)
    print(f"{n:,} particles, {len(per_particle)} per-particle variables, frame {k} of {args.trajectory}\n")
    print("| precision | zlib level | bytes per frame | bytes per particle | write s | vs float64 |")
    print("|---|---|---|---|---|---|")
    for precision, level, size, seconds, ratio in rows:
        name = {"f8": "float64", "f4": "float32"}[precision]
        print(f"| {name} | {level} | {size / 1e6:,.1f} MB | {size / n:.1f} | {seconds:.2f} | {ratio:.2f} |")


def _has(field: str, variables: list[str]) -> bool:
    return ("vx" in variables) if field == "velocity" else field in variables


if __name__ == "__main__":
    main()
