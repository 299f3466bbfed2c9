"""Cost against error for every validation case (issue 5, part 1).

    python benchmarks/cost_error.py            # full sweep
    python benchmarks/cost_error.py --quick    # coarser, shorter, a few minutes

For each case it sweeps resolution and kernel and, at one resolution, the main numerical
options (sound speed via the Mach number, the CFL and viscous time-step factors, and
density diffusion / artificial viscosity where the scene uses them), and records the
error against the case's reference, wall time (compilation excluded: every case runs
once briefly first), steps and particle-steps per second. The implicit viscous step and
the consistency options (kernel correction, geometric pair viscosity, both: issue 13; for
the yield-stress channels, whose defaults are the correction with the pair shear rate, the
defaults before and each part alone) run beside the default at every resolution (default
kernel); ``--consistency`` runs only those rows. ``--pressure`` runs only the pressure
solvers side by side (issue 14): WCSPH and ISPH, each with the implicit viscous step too
where the case has viscosity that sets a step, and implicit WCSPH (always with the implicit
viscous step, which solves its pressure), default kernel, into
``benchmarks/results/pressure/``; a run that fails is a row with its reason. Writes
``benchmarks/results/cost_error.csv``, ``cost_error.md`` (tables, observed convergence
orders) and ``cost_error.png`` (error against wall time with each case's Pareto front;
error against resolution).

Not covered: heat conduction (no heat model yet).
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

import sphflow
from sphflow import validation
from sphflow.fields import fluid_mask

RESULTS = Path(__file__).resolve().parent / "results"
KERNELS = ("wendland_c2", "sextic", "cubic_spline")

# ---------------------------------------------------------------- cases
# each: (scenario builder(resolution, **numerics), error(ds, scenario), resolution label)

WIDTH, NU = 1e-3, 1e-6
TAU0 = 1e-3
CHANNEL_FORCE = 2 * 2.5 * TAU0 / (1000.0 * WIDTH)  # wall stress 2.5 tau0 (tests/test_viscoplastic.py)
A = 0.05715  # Martin & Moyce column width
H = 0.1  # slump column height


def poiseuille(n, quick, **num):
    s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / n, body_force=1e-4, t_end=0.3 if quick else 1.0, **num)
    return s, lambda ds: validation.poiseuille_error(ds, WIDTH, 1e-4, NU)


def couette(n, quick, **num):
    s = sphflow.scenes.couette(width=WIDTH, dx=WIDTH / n, wall_velocity=1.25e-5, t_end=0.3 if quick else 1.0, **num)
    return s, lambda ds: validation.couette_error(ds, WIDTH, 1.25e-5, NU)


def channel(rheology, t_end):
    def build(n, quick, **num):
        s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / n, body_force=CHANNEL_FORCE, rheology=rheology,
                                      t_end=t_end, output_interval=t_end / 2, **num)
        return s, lambda ds: validation.channel_error(ds, s, WIDTH, CHANNEL_FORCE)
    return build


MENDES_DUTRA = {"model": "mendes_dutra", "J": 1.0, "n": 0.5, "shear_rate_scale": 0.1, "viscosity_scale": TAU0 / 0.1}
MENDES_DUTRA_J10 = {**MENDES_DUTRA, "J": 10.0}
BINGHAM = {"model": "bingham", "tau0": TAU0, "plastic_viscosity": 0.01, "m": 50.0}


def hydrostatic(n, quick, **num):
    s = sphflow.scenes.hydrostatic(depth=H, width=H, dx=H / n, t_end=0.3, output_interval=0.1, **num)
    return s, lambda ds: validation.hydrostatic_error(ds, H)


def dam_break(n, quick, **num):
    t_end = 2.5 * math.sqrt(A / (2 * 9.81))  # T = 2.5 in Martin & Moyce's time
    s = sphflow.scenes.dam_break(column_width=A, dx=A / n, t_end=round(t_end, 4), output_interval=0.005, **num)
    return s, lambda ds: float(np.abs(validation.dam_break_front_errors(ds, A)[0]).max())


def spread(n, quick, **num):
    """Roussel & Coussot (2005) spread regime: tests/test_slump.py's column 2H wide, t = 0.04."""
    t_star = 0.04
    ts = math.sqrt(H / 9.81)
    rheology = {"model": "bingham", "tau0": t_star * 1000 * 9.81 * H,
                "plastic_viscosity": 0.01 * 1000 * math.sqrt(9.81 * H) * H, "m": 100 * ts}
    s = sphflow.scenes.slump(column_width=2 * H, column_height=H, dx=H / n, rheology=rheology, **num)
    length, _ = sphflow.analytic.spread_deposit_2d(2 * H * H, rheology["tau0"], 1000.0, 9.81)

    def error(ds):
        x = ds.x.values[-1, fluid_mask(ds)]
        return abs((0.5 * (x.max() - x.min()) + 0.5 * s.dx) / length - 1)
    return s, error


def slump(n, quick, **num):
    t_star = 0.15
    ts = math.sqrt(H / 9.81)
    rheology = {"model": "bingham", "tau0": t_star * 1000 * 9.81 * H,
                "plastic_viscosity": 0.01 * 1000 * math.sqrt(9.81 * H) * H, "m": 100 * ts}
    s = sphflow.scenes.slump(column_width=H, column_height=H, dx=H / n, rheology=rheology, **num)
    return s, lambda ds: abs(validation.slump_of(ds, H, s.dx) - validation.pashias_slump(t_star))


#: case -> (builder, resolutions quick, resolutions full, option variations at the middle resolution,
#:          error name)
CASES = {
    "poiseuille": (poiseuille, (10, 20), (10, 20, 40),
                   [{"mach": 0.05}, {"viscous_dt_factor": 0.02}, {"cfl": 0.2}], "velocity L2, start-up series"),
    "couette": (couette, (10, 20), (10, 20, 40), [{"mach": 0.05}, {"viscous_dt_factor": 0.02}],
                "velocity L2, start-up series"),
    "mendes_dutra_channel": (channel(MENDES_DUTRA, 0.4), (10, 20), (10, 20, 40), [{"mach": 0.05}],
                             "velocity L2, inverted flow curve (J=1, n=0.5)"),
    "bingham_channel": (channel(BINGHAM, 0.12), (10, 20), (10, 20, 40), [{"mach": 0.05}],
                        "velocity L2, inverted flow curve"),
    "mendes_dutra_j10_channel": (channel(MENDES_DUTRA_J10, 0.4), (10, 20), (10, 20, 40), [],
                                 "velocity L2, inverted flow curve (J=10, n=0.5)"),
    "hydrostatic": (hydrostatic, (10, 20), (10, 20, 40), [{"density_diffusion": 0.1}, {"mach": 0.05}, {"cfl": 0.2}],
                    "rms pressure / (rho g H), worst frame"),
    "dam_break": (dam_break, (10, 20), (10, 20, 40),
                  [{"mach": 0.05}, {"cfl": 0.2}, {"artificial_viscosity": 0.0}, {"density_diffusion": 0.0}],
                  "largest |front / Martin & Moyce - 1|, T <= 2.5"),
    "slump": (slump, (10,), (10, 20), [{"mach": 0.05}, {"viscous_scheme": "morris"}],
              "|s' - Pashias|, tau0 / (rho g H) = 0.15"),
    "spread": (spread, (10,), (10, 20, 30), [], "|L / L_Roussel-Coussot - 1|, tau0 / (rho g H) = 0.04"),
}
#: cases with a shear-dependent viscosity (the pair-viscosity means differ only there)
YIELDING = {"mendes_dutra_channel", "bingham_channel", "mendes_dutra_j10_channel", "slump", "spread"}
#: the consistency options of issue 13, beside the default at every resolution (default kernel)
CONSISTENCY = ({"kernel_correction": True}, {"viscosity_mean": "geometric"},
               {"kernel_correction": True, "viscosity_mean": "geometric"})
#: the free-surface flows also take the correction in the velocity gradient alone (the pair terms plain),
#: and the gradient of a quadratic fit (2D)
SURFACE_CONSISTENCY = ({"kernel_correction": "gradient"}, {"kernel_correction": "quadratic"})
SURFACES = {"slump", "spread"}
#: the yield-stress channels' defaults are the correction with the pair shear rate (sphflow.scenes.poiseuille):
#: beside them, the defaults before (plain kernel, geometric mean), the correction with the geometric mean,
#: and the pair shear rate on the plain kernel
CHANNELS = {"mendes_dutra_channel", "bingham_channel", "mendes_dutra_j10_channel"}
CHANNEL_CONSISTENCY = ({"kernel_correction": False, "viscosity_mean": "geometric"}, {"viscosity_mean": "geometric"},
                       {"kernel_correction": False})


IMPLICIT = {"viscosity_solver": "implicit"}
ISPH = {"pressure_solver": "isph"}
IMPLICIT_WCSPH = {"pressure_solver": "implicit_wcsph", **IMPLICIT}  # solved inside the implicit viscous step
#: the pressure solvers' rows of --pressure (the two with the implicit viscous step only where it sets a step)
PRESSURE_ROWS = {"wcsph": {}, "isph": ISPH, "implicit": IMPLICIT, "isph_implicit": {**ISPH, **IMPLICIT},
                 "implicit_wcsph": IMPLICIT_WCSPH}
#: cases where the viscous limit can set the step (the implicit viscous step is a row there)
VISCOUS = {"poiseuille", "couette", "slump", "spread"} | CHANNELS


def _label(options: dict) -> str:
    return ";".join(f"{k}={v}" for k, v in options.items()) or "default"


def measure(case, builder, n, quick, kernel, options, failures=False) -> dict:
    """One run's row; with ``failures`` a run that fails is a row with error NaN and the
    reason (in ``failed``), otherwise the error propagates."""
    s, error = builder(n, quick, kernel=kernel, **options)
    try:
        sphflow.run(s.model_copy(update={"t_end": s.t_end / 200, "output_interval": None, "stop_speed": None}))
        t0 = time.perf_counter()
        ds = sphflow.run(s)
    except sphflow.SimulationError as exc:
        if not failures:
            raise
        return {"case": case, "resolution": n, "kernel": kernel, "options": _label(options), "particles": 0,
                "steps": 0, "wall_s": math.nan, "error": math.nan, "particle_steps_per_s": 0, "sim_time_s": math.nan,
                "failed": str(exc)}
    wall = time.perf_counter() - t0
    steps = int(ds.attrs["steps"])
    particles = ds.sizes["particle"]
    return {
        "case": case, "resolution": n, "kernel": kernel,
        "options": _label(options),
        "particles": particles, "steps": steps, "wall_s": round(wall, 3), "error": error(ds),
        "particle_steps_per_s": round(particles * steps / wall), "sim_time_s": float(ds.time.values[-1]),
        **({"failed": ""} if failures else {}),
    }


def convergence_order(rows: list[dict]) -> float:
    """Least-squares slope of log(error) against log(resolution)."""
    n = np.array([r["resolution"] for r in rows], float)
    e = np.array([r["error"] for r in rows], float)
    if len(n) < 2 or np.any(e <= 0):
        return math.nan
    return float(-np.polyfit(np.log(n), np.log(e), 1)[0])


def pareto(rows: list[dict]) -> list[dict]:
    """Rows no other row beats in both wall time and error (failed runs left out)."""
    front, best = [], math.inf
    for r in sorted((r for r in rows if not r.get("failed")), key=lambda r: (r["wall_s"], r["error"])):
        if r["error"] < best:
            front.append(r)
            best = r["error"]
    return front


def plots(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(2, len(cases), figsize=(3.1 * len(cases), 6.2), squeeze=False)
    for j, case in enumerate(cases):
        mine = [r for r in rows if r["case"] == case]
        ax = axes[0, j]
        for kernel in KERNELS:
            pts = [r for r in mine if r["kernel"] == kernel]
            if pts:
                ax.loglog([r["wall_s"] for r in pts], [r["error"] for r in pts], "o", ms=4, label=kernel)
        front = pareto(mine)
        ax.loglog([r["wall_s"] for r in front], [r["error"] for r in front], "k-", lw=1, label="Pareto front")
        ax.set_title(case, fontsize=8)
        ax.set_xlabel("wall time [s]", fontsize=8)
        ax.set_ylabel("error", fontsize=8)
        ax = axes[1, j]
        for (kernel, options), pts in _series(mine).items():
            ax.loglog([r["resolution"] for r in pts], [r["error"] for r in pts], "o-", ms=4,
                      label=f"{kernel} {options} ({convergence_order(pts):.2f})")
        ax.set_xlabel("particles across / per height", fontsize=8)
        ax.set_ylabel("error", fontsize=8)
        ax.legend(fontsize=6)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _series(rows: list[dict]) -> dict:
    """(kernel, options) -> its rows by resolution, where it was run at more than one."""
    out = {}
    ok = [r for r in rows if not r.get("failed")]
    for key in dict.fromkeys((r["kernel"], r["options"]) for r in ok):
        pts = sorted((r for r in ok if (r["kernel"], r["options"]) == key), key=lambda r: r["resolution"])
        if len({r["resolution"] for r in pts}) > 1:
            out[key] = pts
    return out


def report(rows: list[dict], mode: str) -> str:
    out = [f"# Cost against error ({mode})", ""]
    for case in dict.fromkeys(r["case"] for r in rows):
        mine = [r for r in rows if r["case"] == case]
        out += [f"## {case}: {CASES[case][4]}", "",
                "| resolution | kernel | options | particles | steps | wall_s | error | particle-steps/s |",
                "|---|---|---|---|---|---|---|---|"]
        front = {id(r) for r in pareto(mine)}
        for r in mine:
            if r.get("failed"):
                out.append(f"| {r['resolution']} | {r['kernel']} | {r['options']} | failed: {r['failed']} | | | | |")
                continue
            mark = " *" if id(r) in front else ""
            out.append(f"| {r['resolution']} | {r['kernel']} | {r['options']} | {r['particles']:,} | {r['steps']:,} "
                       f"| {r['wall_s']:.3g} | {r['error']:.3e}{mark} | {r['particle_steps_per_s']:,} |")
        orders = []
        for (kernel, options), pts in _series(mine).items():
            orders.append(f"{kernel} {options} {convergence_order(pts):.2f}")
        out += ["", f"Observed convergence orders: {', '.join(orders)}. "
                "`*`: on the Pareto front (no run is both faster and more accurate).", ""]
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--consistency", action="store_true",
                    help="only the default kernel, with and without the consistency options (issue 13)")
    ap.add_argument("--pressure", action="store_true",
                    help="only the default kernel, WCSPH against ISPH (and each with the implicit viscous step) "
                    "and implicit WCSPH")
    ap.add_argument("--solvers", nargs="*", choices=list(PRESSURE_ROWS), default=list(PRESSURE_ROWS),
                    help="with --pressure: only these solvers' rows (with --merge the others' are kept)")
    ap.add_argument("--only", nargs="*", default=None, metavar="LABEL",
                    help="only the option rows with these labels (as in the tables: default, "
                    "kernel_correction=quadratic, ...); with --merge the cases' other rows are kept")
    ap.add_argument("--merge", action="store_true",
                    help="keep the other cases' rows of the existing CSV (rerun some cases only)")
    args = ap.parse_args()
    global RESULTS
    if args.quick:  # quick results never overwrite the full ones
        RESULTS = RESULTS / "quick"
    if args.consistency:
        RESULTS = RESULTS / "consistency"
    if args.pressure:
        RESULTS = RESULTS / "pressure"
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in args.cases:
        builder, res_quick, res_full, variations, _ = CASES[case]
        resolutions = res_quick if args.quick else res_full
        if args.pressure:
            solvers = [PRESSURE_ROWS[name] for name in args.solvers
                       if case in VISCOUS or name not in ("implicit", "isph_implicit")]
            for n in resolutions:
                for options in solvers:
                    rows.append(measure(case, builder, n, args.quick, KERNELS[0], options, failures=True))
                    print(rows[-1], flush=True)
            continue
        kernels = KERNELS[:2] if args.quick else KERNELS
        for n in resolutions:
            for kernel in kernels[:1] if args.consistency else kernels:
                if args.only is not None and "default" not in args.only:
                    break
                rows.append(measure(case, builder, n, args.quick, kernel, {}))
                print(rows[-1], flush=True)
            # the consistency options, and the implicit viscous step, beside the default
            extra = list(CHANNEL_CONSISTENCY) if case in CHANNELS else \
                [o for o in CONSISTENCY if case in YIELDING or "viscosity_mean" not in o]
            if case in SURFACES:
                extra += SURFACE_CONSISTENCY
            if not args.consistency:
                extra.append(IMPLICIT)
            if args.only is not None:
                extra = [o for o in extra if _label(o) in args.only]
            for options in extra:
                rows.append(measure(case, builder, n, args.quick, KERNELS[0], options))
                print(rows[-1], flush=True)
        if args.consistency:
            variations = []
        middle = resolutions[len(resolutions) // 2] if len(resolutions) > 1 else resolutions[0]
        for options in variations:
            rows.append(measure(case, builder, middle, args.quick, KERNELS[0], options))
            print(rows[-1], flush=True)
    if args.merge and (RESULTS / "cost_error.csv").exists():
        with (RESULTS / "cost_error.csv").open() as fh:
            rerun = {_label(PRESSURE_ROWS[name]) for name in args.solvers} if args.pressure else \
                (set(args.only) if args.only is not None else None)
            kept = [r for r in csv.DictReader(fh)
                    if r["case"] not in args.cases or (rerun is not None and r["options"] not in rerun)]
        for r in kept:
            for k in ("resolution", "particles", "steps", "particle_steps_per_s"):
                r[k] = int(float(r[k]))
            for k in ("wall_s", "error", "sim_time_s"):
                r[k] = float(r[k])
        rows = [r for case in CASES for r in kept + rows if r["case"] == case]
    with (RESULTS / "cost_error.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    text = report(rows, "quick" if args.quick else "full")
    (RESULTS / "cost_error.md").write_text(text + "\n")
    plots(rows, RESULTS / "cost_error.png")
    print(text)


if __name__ == "__main__":
    main()
