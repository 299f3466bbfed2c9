"""J = 1e3 Mendes-Dutra slump (tests/test_implicit_viscosity.py's stiff column, H/dx = 10, t = 0.6 s)
with the implicit viscous step: WCSPH against the incompressible pressure solver, side by
side in one process, one thread (issue 14, must-show 3). Deposit: height and half-width of
the last frame; wall time of run() after a warm-up run of each configuration.

    .venv/bin/python benchmarks/pressure_solver_slump.py
    .venv/bin/python benchmarks/pressure_solver_slump.py --hdx 20   # the same at H/dx = 20
    .venv/bin/python benchmarks/pressure_solver_slump.py --steps   # the deposit at 0.3 s against the step

``--steps``: the same column read at t = 0.3 s as height / half-width, WCSPH at three Mach
numbers (its incompressible limit) beside ISPH at shorter and shorter force steps (docs/benchmarks.md,
"ISPH at steps shorter than the Courant step").
"""

import math
import sys
import time

import numba

import sphflow
from sphflow.fields import fluid_mask


def stiff_slump(j: float = 1e3, hdx: int = 10, **numerics):
    h = 0.1
    gamma = math.sqrt(9.81 / h)
    tau0 = 0.1 * 1000.0 * 9.81 * h
    law = {"model": "mendes_dutra", "J": j, "n": 0.5, "shear_rate_scale": gamma, "viscosity_scale": tau0 / gamma}
    return sphflow.scenes.slump(column_width=h, column_height=h, dx=h / hdx, rheology=law, t_end=0.6,
                                output_interval=0.02, threads=1, viscosity_solver="implicit", **numerics)


def deposit(ds):
    """Height and half-width (the outermost particles) and two integral measures, the spread
    ``std(x)`` and the mean height ``mean(y)`` of the fluid [m]."""
    f = fluid_mask(ds)
    x, y = ds.x.values[-1, f], ds.y.values[-1, f]
    return float(y.max()), float(0.5 * (x.max() - x.min())), float(x.std()), float(y.mean())


def main():
    numba.set_num_threads(1)
    hdx = int(sys.argv[sys.argv.index("--hdx") + 1]) if "--hdx" in sys.argv else 10
    rows = []
    configurations = (("implicit viscosity + WCSPH", {}),
                      ("implicit viscosity + implicit WCSPH (Picard 2, its default)", {"pressure_solver": "implicit_wcsph"}),
                      ("implicit viscosity + implicit WCSPH, Picard 1 (lagged viscosity)",
                       {"pressure_solver": "implicit_wcsph", "picard_iterations": 1}),
                      ("implicit viscosity + ISPH", {"pressure_solver": "isph"}))  # (IISPH removed: docs/numerics.md)
    for label, kw in configurations:
        s = stiff_slump(hdx=hdx, **kw)
        sphflow.run(s.model_copy(update={"t_end": 0.02, "output_interval": None}))
        t0 = time.perf_counter()
        try:
            ds = sphflow.run(s)
        except Exception as exc:  # noqa: BLE001 - report, do not hide
            rows.append((label, f"failed: {exc}"))
            continue
        wall = time.perf_counter() - t0
        rows.append((label, ds.attrs["steps"], wall, *deposit(ds), ds.attrs["pressure_iterations_per_step"],
                     ds.attrs["implicit_viscous_iterations_per_step"]))
    ok = [r for r in rows if len(r) > 2]
    print(f"H/dx = {hdx}\n")
    print("| run | steps | wall_s | height [cm] | half-width [cm] | std(x) [cm] | mean(y) [cm] | pressure it/step "
          "| viscous CG it/step |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if len(r) == 2:
            print(f"| {r[0]} | {r[1]} | | | | | | | |")
        else:
            print(f"| {r[0]} | {r[1]} | {r[2]:.2f} | {100 * r[3]:.3f} | {100 * r[4]:.3f} | {100 * r[5]:.3f} "
                  f"| {100 * r[6]:.3f} | {r[7]:.2f} | {r[8]:.1f} |")
    if ok and ok[0][0].endswith("WCSPH"):
        a = ok[0]
        for b in ok[1:]:
            print(f"\n{b[0]}: wall ratio to WCSPH {b[2] / a[2]:.2f}; against the WCSPH run: height "
                  f"{b[3] / a[3] - 1:+.2%}, half-width {b[4] / a[4] - 1:+.2%}, std(x) {b[5] / a[5] - 1:+.2%}, "
                  f"mean(y) {b[6] / a[6] - 1:+.2%}")


def step_study():
    numba.set_num_threads(1)
    print("| run | steps | wall_s | height [cm] | half-width [cm] | pressure it/step |")
    print("|---|---|---|---|---|---|")
    runs = [("WCSPH, Mach 0.1 (default)", {}), ("WCSPH, Mach 0.05", {"mach": 0.05}),
            ("WCSPH, Mach 0.025", {"mach": 0.025})]
    runs += [(f"ISPH, force_dt_factor {f}", {"pressure_solver": "isph", "force_dt_factor": f})
             for f in (0.125, 0.03, 0.01)]
    runs += [(f"implicit WCSPH, force_dt_factor {f}", {"pressure_solver": "implicit_wcsph", "force_dt_factor": f})
             for f in (0.125, 0.03, 0.01)]
    for label, kw in runs:
        s = stiff_slump(**kw).model_copy(update={"t_end": 0.3})
        sphflow.run(s.model_copy(update={"t_end": 0.02, "output_interval": None}))  # compiled before timing
        t0 = time.perf_counter()
        ds = sphflow.run(s)
        wall = time.perf_counter() - t0
        hgt, half = deposit(ds)[:2]
        it = f"{ds.attrs['pressure_iterations_per_step']:.2f}" if "pressure_solver" in kw else ""
        print(f"| {label} | {ds.attrs['steps']} | {wall:.1f} | {100 * hgt:.2f} | {100 * half:.2f} | {it} |",
              flush=True)


if __name__ == "__main__":
    step_study() if "--steps" in sys.argv[1:] else main()
