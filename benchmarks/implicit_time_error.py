"""The implicit viscous step's time-error control on stiff channel start-ups.

    python benchmarks/implicit_time_error.py                 # J = 1e2, 1e3 (explicit references cached)
    python benchmarks/implicit_time_error.py --j 100 --t-end 0.1

A Mendes-Dutra channel from rest (tests/test_flows.py's: wall stress 2.5 tau0, n = 0.5, 20
across), driven by its body force to the end of the transient; both solvers with the operators
the implicit step takes (no kernel correction, the geometric pair viscosity), so that the
difference is the time error. The explicit run is the
reference (its velocity profile per frame is kept in results/implicit/startup_*.npz, keyed by
the scenario, so a rerun does not redo it); against it, side by side in one process after a
warm-up: the implicit step at the default time tolerance, at 10x and 0.1x it, and with the
control off (tolerance 1: the sound limit governs, the step before the control). Per row: the
largest difference of the velocity over the frames, relative to the explicit run's largest
speed in that frame; wall time, steps and the steps each limit set.
Results: results/implicit_time_error.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import sphflow
from sphflow.fields import fluid_mask

RESULTS = Path(__file__).resolve().parent / "results"
WIDTH, TAU0, GAMMA_S, RHO0 = 1e-3, 1e-3, 0.1, 1000.0
FORCE = 2 * 2.5 * TAU0 / (RHO0 * WIDTH)


def channel(j: float, t_end: float, frames: int = 10, **numerics) -> sphflow.Scenario:
    law = {"model": "mendes_dutra", "J": j, "n": 0.5, "shear_rate_scale": GAMMA_S, "viscosity_scale": TAU0 / GAMMA_S}
    return sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=FORCE, rheology=law, rho0=RHO0,
                                     t_end=t_end, output_interval=t_end / frames, kernel_correction=False,
                                     viscosity_mean="geometric", **numerics)


def profiles(ds) -> np.ndarray:
    """The fluid's x velocity per frame, in particle-id order (frames x fluid particles)."""
    return ds.vx.values[:, fluid_mask(ds)]


def timed(s: sphflow.Scenario) -> tuple[object, float]:
    t0 = time.perf_counter()
    ds = sphflow.run(s)
    return ds, time.perf_counter() - t0


def reference(j: float, t_end: float) -> tuple[np.ndarray, float, int]:
    """The explicit run's profiles, wall time and steps, cached by J and t_end (J = 1e4 takes 7.5 M
    steps, 30 min): delete the file after a change to the scene or the explicit step. The file keeps
    the scenario it ran."""
    s = channel(j, t_end, viscosity_solver="explicit")
    path = RESULTS / "implicit" / f"startup_J{j:g}_t{t_end:g}.npz"
    if path.exists():
        z = np.load(path)
        return z["u"], float(z["wall"]), int(z["steps"])
    ds, wall = timed(s)
    u = profiles(ds)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, u=u, wall=wall, steps=int(ds.attrs["steps"]), scenario=ds.attrs["scenario"])
    return u, wall, int(ds.attrs["steps"])


def compare(j: float, t_end: float, default: float) -> list[dict]:
    u_ref, wall_ref, steps_ref = reference(j, t_end)
    rows = [dict(J=j, run="explicit", tolerance="", wall_s=wall_ref, steps=steps_ref, diff=0.0, limits="viscous")]
    for label, tol in (("implicit, control off", 1.0), ("implicit, 10x tolerance", 10 * default),
                       ("implicit, default", default), ("implicit, 0.1x tolerance", 0.1 * default)):
        ds, wall = timed(channel(j, t_end, viscosity_solver="implicit", implicit_time_tolerance=min(tol, 1.0)))
        u = profiles(ds)
        diff = max(float(np.abs(u[k] - u_ref[k]).max() / np.abs(u_ref[k]).max()) for k in range(1, u.shape[0]))
        limits = ", ".join(f"{k[len('steps_limited_by_'):]} {int(v)}" for k, v in ds.attrs.items()
                           if k.startswith("steps_limited_by_") and int(v) > 0)
        rows.append(dict(J=j, run=label, tolerance=f"{min(tol, 1.0):g}", wall_s=wall, steps=int(ds.attrs["steps"]),
                         diff=diff, limits=limits))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--j", type=float, nargs="*", default=[100.0, 1000.0])
    ap.add_argument("--t-end", type=float, default=0.1)
    args = ap.parse_args()
    from sphflow.numerics import TIME_TOLERANCE as default
    for solver in ("explicit", "implicit"):  # warm-up: no timing below counts compilation
        sphflow.run(channel(10.0, 1e-3, viscosity_solver=solver))
    rows = [r for j in args.j for r in compare(j, args.t_end, default)]
    lines = ["# Implicit time-error control: Mendes-Dutra channel start-ups, 20 across", "",
             f"t_end = {args.t_end} s; diff = largest |u - u_explicit| over the frames / the explicit largest speed "
             "of that frame; one thread as set by the caller. The explicit rows' wall times are from the run that "
             "filled the cache (another invocation, another load: the speed-ups are indicative; the step counts "
             "are exact).", "",
             "| J | run | time tolerance | wall [s] | speed-up | steps | diff | steps by limit |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ref = next(x for x in rows if x["J"] == r["J"] and x["run"] == "explicit")
        lines.append(f"| {r['J']:g} | {r['run']} | {r['tolerance']} | {r['wall_s']:.2f} | "
                     f"{ref['wall_s'] / r['wall_s']:.0f}x | {r['steps']} | {100 * r['diff']:.2f} % | {r['limits']} |")
    out = RESULTS / "implicit_time_error.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
