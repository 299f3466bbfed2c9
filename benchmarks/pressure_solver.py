"""sphflow's incompressible pressure solver against SPlisHSPlasH's DFSPH (issue 14's must-show).

    .venv/bin/python benchmarks/pressure_solver.py [--dx 0.02] [--tf 0.7] [--skip-wcsph] [--repeats 3]

One invocation, one thread each, one code at a time, each in its own subprocess:

* sphflow, ``numerics.pressure_solver = "isph"`` (the projection; its defaults otherwise:
  Wendland C2, h = 3 dx, alpha = 0.02, Courant 0.1) (IISPH was removed: docs/numerics.md);
* sphflow ``"implicit_wcsph"`` (WCSPH's pressure solved by backward Euler in the implicit viscous
  step; its defaults otherwise, Mach 0.1, and at Mach 0.05: twice the sound speed, a stiffer
  solve, the front nearer Martin & Moyce's), and at Mach 0.05 with SPlisHSPlasH's kernel support
  (h = 2 dx, its four particle radii; sphflow's default is 3 dx), Courant 0.15 (the default's
  0.3 dx a step at that h) and a CG tolerance of 1e-3 (at 1e-5: 1.4x the wall, the front's mean
  the same, its worst point a point further: docs/benchmarks.md), then that row and DFSPH again,
  back to back, ``--repeats`` times (the machine's speed drifts over minutes);
* sphflow WCSPH (the seed's method and the reference; Mach 0.1);
* SPlisHSPlasH 2.19 (pysplishsplash, ``benchmarks/peers/.venv``: ``bash
  benchmarks/peers/setup.sh`` or ``pip install pysplishsplash`` there), ``simulationMethod`` 4
  (DFSPH) with its own defaults for the solver and the time step (CFL): the density tolerance
  ``maxError`` 0.01 % (its average compression after the step) and the divergence tolerance
  ``maxErrorV`` 0.1 %; and again at ``maxError`` 0.1 % for reference; volume-map walls (the scene
  of benchmarks/peers/run_peers.py, whose WCSPH settings are dropped).

Beside each incompressible solver's residual (``density_error``), ISPH's rows give the
compression its steps actually left (``compression_max``, ``compression_mean``: the summation
density's largest and mean ``max(rho / rho_lattice - 1, 0)`` over the fluid after a step, the
largest over the run), the measure DFSPH's ``maxError`` bounds on its own average.

The scene is the peers' 2D dam break: a 1 m x 2 m water column (Martin & Moyce's n^2 = 2,
whose front the package tabulates) at the left wall of a tank 4 m long, spacing ``dx``,
to ``t``. Wall times: sphflow's ``run()`` after an in-process warm-up run (compilation
excluded), SPlisHSPlasH's own "Time sum: SimStep". Front error: the largest fluid x over a
(the wall surface is x = 0 in both) against Martin & Moyce at their tabulated times
``T = t sqrt(2 g / a)`` up to t, interpolated between frames every 0.01 s; mean and max
of ``|Z / Z_MM - 1|``. Results to benchmarks/results/pressure_solver.md (and .csv).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "peers"))
from run_peers import SPLASH, gldispatch, vtk_points  # noqa: E402

G, A, H, L = 9.81, 1.0, 2.0, 4.0


def martin_moyce_errors(t: np.ndarray, front: np.ndarray) -> tuple[float, float]:
    from sphflow.analytic import martin_moyce_front

    ref = martin_moyce_front()
    t_star = t * math.sqrt(2 * G / A)
    inside = ref[:, 0] <= t_star[-1] + 1e-9
    rel = np.interp(ref[inside, 0], t_star, front / A) / ref[inside, 1] - 1.0
    return float(np.abs(rel).mean()), float(np.abs(rel).max())


SPHFLOW_CASE = r"""
import json, sys, time, numpy as np, sphflow
from sphflow.fields import fluid_mask
dx, tf, solver = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
kw = {} if solver == "wcsph" else {"pressure_solver": solver, **json.loads(sys.argv[4])}
s = sphflow.scenes.dam_break(column_width=1.0, column_height=2.0, tank_length=4.0, dx=dx, t_end=tf,
                             output_interval=0.01, threads=1, **kw)
sphflow.run(s.model_copy(update={"t_end": 0.02, "output_interval": None}))
t0 = time.perf_counter()
ds = sphflow.run(s)
wall = time.perf_counter() - t0
f = fluid_mask(ds)
out = dict(steps=int(ds.attrs["steps"]), wall_s=wall, fluid=int(f.sum()), t=ds.time.values.tolist(),
           front=ds.x.values[:, f].max(axis=1).tolist(),
           iterations_per_step=float(ds.attrs["pressure_iterations_per_step"]),
           density_error_max=float(ds.attrs["pressure_density_error_max"]),
           compression_max=float(ds.compression_max.values.max()), compression_mean=float(ds.compression_mean.values.max()),
           viscous_iterations_per_step=float(ds.attrs.get("implicit_viscous_iterations_per_step", 0.0)))
print("RESULT " + json.dumps(out))
"""


def run_sphflow(dx: float, tf: float, solver: str, label: str = "", **numerics) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-c", SPHFLOW_CASE, repr(dx), repr(tf), solver, json.dumps(numerics)],
                         env=env, capture_output=True, text=True)
    for line in reversed(res.stdout.splitlines()):
        if line.startswith("RESULT "):
            r = json.loads(line[7:])
            mean, worst = martin_moyce_errors(np.array(r["t"]), np.array(r["front"]))
            return dict(code=f"sphflow {solver.upper()}{label}", status="ok", steps=r["steps"], wall_s=r["wall_s"],
                        fluid=r["fluid"], front_mean=mean, front_max=worst,
                        iterations=(r["viscous_iterations_per_step"] if solver == "implicit_wcsph"
                                    else r["iterations_per_step"] if solver != "wcsph" else None),
                        density_error=r["density_error_max"] if solver != "wcsph" else None,
                        compression_max=r["compression_max"] if solver == "isph" else None,
                        compression_mean=r["compression_mean"] if solver == "isph" else None)
    return dict(code=f"sphflow {solver.upper()}{label}",
                status="failed: " + (res.stderr.strip().splitlines() or ["?"])[-1][:160])


def run_splash(dx: float, tf: float, work: Path, max_error: float | None = None) -> dict:
    """SPlisHSPlasH DFSPH at its defaults, or with the density tolerance ``max_error`` [%]."""
    import re

    code = "SPlisHSPlasH DFSPH" + (" (defaults: maxError 0.01 %)" if max_error is None else f" (maxError {max_error:g} %)")

    work.mkdir(parents=True, exist_ok=True)
    r = dx / 2
    box = HERE / "peers" / ".venv" / "bin" / "data" / "models" / "UnitBox.obj"
    scene = {
        "Configuration": {
            "sim2D": True, "particleRadius": r, "simulationMethod": 4, "gravitation": [0, -G, 0],
            "stopAt": tf, "boundaryHandlingMethod": 2, "enablePartioExport": False, "enableVTKExport": True,
            "dataExportFPS": 100, "particleAttributes": "velocity",
            **({} if max_error is None else {"maxError": max_error}),
        },
        "Materials": [{"id": "Fluid", "density0": 1000, "viscosityMethod": 1, "viscosity": 1e-6}],
        "RigidBodies": [{
            "geometryFile": str(box), "translation": [2, 2, 0], "scale": [4, 4, 1], "isDynamic": False,
            "isWall": True, "mapInvert": True, "mapThickness": 0.0, "mapResolution": [80, 80, 1],
        }],
        "FluidBlocks": [{"denseMode": 0, "start": [-r, -r, -0.5], "end": [A, H, 0.5]}],
    }
    path = work / "dam_break_dfsph.json"
    path.write_text(json.dumps(scene, indent=1))
    env = dict(os.environ, OMP_NUM_THREADS="1", OMP_WAIT_POLICY="PASSIVE")
    lib = gldispatch()
    if lib:
        env["LD_PRELOAD"] = lib
    out = work / "out"
    res = subprocess.run([str(SPLASH), "--no-gui", "--no-cache", "--output-dir", str(out), str(path.resolve())],
                         env=env, capture_output=True, text=True)
    text = res.stdout + res.stderr
    (work / "run.log").write_text(text)
    tot = re.search(r"Time sum: SimStep: ([\d.eE+-]+) ms", text)
    avg = re.search(r"Average time: SimStep: ([\d.eE+-]+) ms", text)
    nf = re.search(r"Number of fluid particles: (\d+)", text)
    if res.returncode != 0 or not (tot and avg):
        return dict(code=code, status=f"failed rc={res.returncode}")
    frames = sorted((out / "vtk").glob("ParticleData_Fluid_*.vtk"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    front = np.array([vtk_points(p)[:, 0].max() for p in frames])
    t = np.arange(len(frames)) / 100.0
    mean, worst = martin_moyce_errors(t[t <= tf + 1e-9], front[t <= tf + 1e-9])
    return dict(code=code, status="ok", steps=int(round(float(tot.group(1)) / float(avg.group(1)))),
                wall_s=float(tot.group(1)) / 1000, fluid=int(nf.group(1)) if nf else None,
                front_mean=mean, front_max=worst, iterations=None, density_error=None)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, default=0.02)
    ap.add_argument("--tf", type=float, default=0.7)
    ap.add_argument("--skip-wcsph", action="store_true")
    ap.add_argument("--repeats", type=int, default=3, help="DFSPH / tuned implicit WCSPH pairs run again back to back")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "pressure_solver")
    args = ap.parse_args()
    t0 = time.perf_counter()
    load = os.getloadavg()[0]
    # implicit WCSPH at the settings that reach DFSPH's front (the module docstring)
    fast = {"viscosity_solver": "implicit", "mach": 0.05, "h_over_dx": 2.0, "courant": 0.15, "implicit_tolerance": 1e-3}
    fast_label = " (Mach 0.05, h = 2 dx, Courant 0.15, tolerance 1e-3)"
    rows = [run_sphflow(args.dx, args.tf, "isph"),
            run_sphflow(args.dx, args.tf, "isph", " (tolerance 1e-4: DFSPH's maxError)", pressure_tolerance=1e-4),
            run_sphflow(args.dx, args.tf, "implicit_wcsph", " (with the implicit viscous step)",
                        viscosity_solver="implicit"),
            run_sphflow(args.dx, args.tf, "implicit_wcsph", " (Mach 0.05)", viscosity_solver="implicit", mach=0.05),
            run_sphflow(args.dx, args.tf, "implicit_wcsph", fast_label, **fast),
            run_splash(args.dx, args.tf, Path("/tmp/psolve_splash_run")),
            run_splash(args.dx, args.tf, Path("/tmp/psolve_splash_run"), max_error=0.1)]
    if not args.skip_wcsph:
        rows.append(run_sphflow(args.dx, args.tf, "wcsph"))
    ref = next((r for r in rows if r["code"].startswith("SPlisHSPlasH DFSPH (defaults") and r["status"] == "ok"), None)
    for r in rows:
        if ref and r["status"] == "ok":
            r["wall_vs_splash"] = r["wall_s"] / ref["wall_s"]
    keys = ["code", "status", "fluid", "steps", "wall_s", "wall_vs_splash", "front_mean", "front_max", "iterations",
            "density_error", "compression_max", "compression_mean"]
    # the machine's speed drifts by 10-20 % over minutes: the closest pair again, back to back
    pairs = []
    for _ in range(args.repeats):
        splash = run_splash(args.dx, args.tf, Path("/tmp/psolve_splash_run"))
        ours = run_sphflow(args.dx, args.tf, "implicit_wcsph", fast_label, **fast)
        if splash["status"] == "ok" and ours["status"] == "ok":
            pairs.append((splash["wall_s"], ours["wall_s"]))

    def fmt(v):
        if v is None:
            return ""
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    lines = [f"# Pressure solver: 2D dam break, 1 m x 2 m column, 4 m tank, dx = {args.dx}, t = {args.tf} s, one thread",
             "", f"`benchmarks/pressure_solver.py`, one invocation ({time.perf_counter() - t0:.0f} s, load average "
             f"{load:.2f} at the start, on a 2-core machine shared with other jobs). wall_s: sphflow's run() after "
             "an in-process warm-up (no compilation), SPlisHSPlasH's SimStep total. front: |Z/Z_MM - 1| against "
             "Martin & Moyce (1952), n^2 = 2, at their times up to t. iterations: CG (ISPH, implicit WCSPH's viscous "
             "and acoustic solve) iterations per step; "
             "density_error: the largest average density error a step's solve ended with; compression_max / "
             "compression_mean (ISPH): the summation density's largest and mean compression over the fluid after a "
             "step, the largest over the run (DFSPH's solver holds its mean below maxError each step). What the figures "
             "mean for the issue, robustness, the tank at rest and the slump: pressure_solver_notes.md.", "",
             "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r.get(k)) for k in keys) + " |" for r in rows]
    if pairs:
        lines += ["", (f"SPlisHSPlasH DFSPH and sphflow IMPLICIT_WCSPH{fast_label}, again back to back in the same "
                       "invocation (DFSPH first):"), "", "| DFSPH wall_s | implicit WCSPH wall_s | ratio |", "|---|---|---|"]
        lines += [f"| {a:.3g} | {b:.3g} | {b / a:.3g} |" for a, b in pairs]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    with open(args.out.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
