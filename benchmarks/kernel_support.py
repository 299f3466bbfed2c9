"""Kernel support in 3D: accuracy against cost at h/dx = 3, 2.5 and 2 (issue 35, part 4).

    python benchmarks/kernel_support.py                      # every case at every point
    python benchmarks/kernel_support.py --cases tank slump   # some of them
    python benchmarks/kernel_support.py --points wendland_c2@3 wendland_c2@2

``h`` is the kernel's support radius (``numerics.h_over_dx``). The points are the default kernel
(Wendland C2) at 3 (the default), 2.5 and 2, and the cubic spline at 2 (SPlisHSPlasH's support,
four particle radii). Each case is a 3D validation case with its reference and the tolerance its
test holds it to:
Each case is a 3D validation case with its reference and the tolerance its test holds it to:

    tank        hydrostatic tank (0.1 deep, 0.05 wide, dx 0.005) to 0.3 s: rms and largest pressure
                error against rho0 g (H - z) (tests: 2 % / 4 % of rho0 g H), drift (0.25 dx), largest speed
    dam_break   Martin & Moyce column (a = 2.25 in) at a / 10 and a / 20, extruded a deep: front against
                their table, mean and largest |error| (tests: 20 %)
    slump       Bingham cylinder, H/dx 10, tau0 = 0.2 rho0 g H: slump against the von Mises Pashias
                relation 0.286 (tests: 1.25 dx / H = 0.125)
    conduction  a temperature step in a triply periodic block at rest (26 along the step, 10 x 10
                across, 100 K): largest error against erfc (tests, 2D: 0.3 K)
    melting     the 3D melting cylinder (dx 0.0125, J_solid 1e4) to 0.5 s: no reference; its height,
                spread and melted fraction beside the default's

Every run takes one thread, the scene's defaults otherwise (the solvers ``auto`` picks, recorded),
and runs after a short run of the same case has loaded the compiled code, so ``wall`` excludes
compilation. ``neighbours`` is the mean count of particles within h of a fluid particle at the start
(itself excluded). All runs of one invocation are compared; the machine is shared, so the
``other jobs' cores`` column says how busy the rest of it was. Writes
``benchmarks/results/kernel_support.md`` (and ``.csv``; a run of some cases or points:
``kernel_support_subset``).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import sphflow
from sphflow import validation
from sphflow.analysis import melt_progress
from sphflow.analytic import periodic_temperature_step
from sphflow.derived import derive
from sphflow.engine.kernels import kernel_gradient, kernel_value
from sphflow.fields import FLUID, fluid_mask
from sphflow.particles import build_particles

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scaling import OtherLoad  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
# (kernel, h/dx): the default kernel at three supports, and the cubic spline at SPlisHSPlasH's 2 dx
POINTS = (("wendland_c2", 3.0), ("wendland_c2", 2.5), ("wendland_c2", 2.0), ("cubic_spline", 2.0))
A = 0.05715  # Martin & Moyce's column width
G, RHO0 = 9.81, 1000.0


def _drift(ds, f) -> float:
    return float(np.sqrt(sum((ds[c].values[:, f] - ds[c].values[0, f]) ** 2 for c in "xyz")).max())


# ---------------------------------------------------------------- cases
# each builder(numerics, short) -> (scenario, measure(ds) -> {metric: value}, {metric: tolerance})


def tank(num, short):
    depth, dx = 0.1, 0.005
    s = sphflow.scenes.hydrostatic(depth=depth, width=0.05, dx=dx, dim=3, t_end=0.01 if short else 0.3,
                                   output_interval=0.01 if short else 0.05, **num)

    def measure(ds):
        f = fluid_mask(ds)
        scale = RHO0 * G * depth
        p_ref = RHO0 * G * (depth - ds.z.values[:, f])
        err = np.abs(ds.pressure.values[1:, f] - p_ref[1:])
        return {"rms p error / rho g H": validation.hydrostatic_error(ds, depth),
                "max p error / rho g H": float(err.max() / scale),
                "drift / dx": _drift(ds, f) / dx,
                "max speed / sqrt(2 g H)": float(ds.max_speed.values.max() / math.sqrt(2 * G * depth))}
    return s, measure, {"rms p error / rho g H": 0.02, "max p error / rho g H": 0.04, "drift / dx": 0.25,
                        "max speed / sqrt(2 g H)": 0.01}


def dam_break(per_width):
    def build(num, short):
        s = sphflow.scenes.dam_break(column_width=A, dx=A / per_width, dim=3, output_interval=0.005,
                                     **({"t_end": 0.01} if short else {}), **num)

        def measure(ds):
            rel, _ = validation.dam_break_front_errors(ds, A)
            return {"front mean |error|": float(np.abs(rel).mean()), "front max |error|": float(np.abs(rel).max())}
        return s, measure, {"front max |error|": 0.20}
    return build


def slump(num, short):
    height, per = 0.1, 10
    t_star = 0.2
    rheology = {"model": "bingham", "tau0": t_star * RHO0 * G * height,
                "plastic_viscosity": 0.01 * RHO0 * math.sqrt(G * height) * height, "m": 100 * math.sqrt(height / G)}
    s = sphflow.scenes.slump(column_width=height, column_height=height, dx=height / per, rheology=rheology, dim=3,
                             floor_length=0.3, **({"t_end": 0.005} if short else {}), **num)
    reference = validation.pashias_slump_cylinder(t_star)

    def measure(ds):
        s_sph = validation.slump_of(ds, height, height / per)
        return {"slump s'": s_sph, "|s' - von Mises Pashias|": abs(s_sph - reference),
                "stopped at [s]": float(ds.attrs["stopped_at_rest_s"])}
    return s, measure, {"|s' - von Mises Pashias|": 1.25 / per}


def conduction(num, short):
    length, n = 0.1, 26  # even: the step at L/2 falls between two layers
    dx = length / n
    k_cond, cp = 1.0, 1.0
    alpha = k_cond / (RHO0 * cp)
    width = 10 * dx  # a periodic axis spans at least 3 h
    t_end = 0.02 * length**2 / alpha
    s = sphflow.Scenario(
        dim=3, gravity=[0.0, 0.0, 0.0], dx=dx, t_end=0.05 * t_end if short else t_end,
        domain={"lo": [0, 0, 0], "hi": [width, width, length], "periodic": [True, True, True]},
        fluid=[{"lo": [0, 0, 0], "hi": [width, width, length / 2], "temperature": 300.0, "hydrostatic": False},
               {"lo": [0, 0, length / 2], "hi": [width, width, length], "temperature": 400.0, "hydrostatic": False}],
        material={"rho0": RHO0, "rheology": {"model": "newtonian", "viscosity": 1e-3}},
        heat={"conductivity": k_cond, "heat_capacity": cp, "initial_temperature": 300.0},
        numerics={"reference_speed": 0.01, "reference_length": 0.1, **num},
    )

    def measure(ds):
        f = fluid_mask(ds)
        z, temp = ds.z.values[-1, f], ds.temperature.values[-1, f]
        exact = periodic_temperature_step(z, float(ds.time[-1]), length, alpha, 300.0, 400.0)
        return {"max T error [K]": float(np.abs(temp - exact).max())}
    return s, measure, {"max T error [K]": 0.3}


def melting(num, short):
    s = sphflow.scenes.melting(dim=3, shape="cylinder", dx=0.0125, plate_length=0.2, J_solid=1e4,
                               t_end=0.005 if short else 0.5, **num)

    def measure(ds):
        m = melt_progress(ds).isel(time=-1)
        return {"height [mm]": 1e3 * float(m.height), "spread [mm]": 1e3 * float(m.spread),
                "above liquidus": float(m.above_liquidus), "mean T [K]": float(m.mean_temperature)}
    return s, measure, {}


CASES = {
    "tank": tank,
    "dam_break_a10": dam_break(10),
    "dam_break_a20": dam_break(20),
    "slump": slump,
    "conduction": conduction,
    "melting": melting,
}


# ---------------------------------------------------------------- runs


def neighbours_per_particle(scenario) -> float:
    derived = derive(scenario)
    particles = build_particles(scenario, derived)
    pos, fluid, h = particles.pos, particles.kind == FLUID, derived.h
    lo, hi = np.asarray(scenario.domain.lo), np.asarray(scenario.domain.hi)
    # a periodic axis wraps at the domain's span; the others get a box too large to wrap
    box = np.where(np.asarray(scenario.domain.periodic or [False] * scenario.dim), hi - lo, 10.0 * (hi - lo))
    tree = cKDTree(pos - lo, boxsize=box)
    return float(np.mean([len(c) - 1 for c in tree.query_ball_point(pos[fluid] - lo, h * (1 - 1e-9))]))


def lattice_moments(kernel: str, h: float, dim: int = 3) -> tuple[float, float]:
    """On the cubic lattice of spacing 1 (interior, full support): ``sum_j W_ij`` (the summation
    density over rho0, 1 in the continuum) and ``-sum_j r_ij . grad_i W_ij / dim`` (the factor the
    lattice puts on a linear field's difference gradient and on Brookshaw's Laplacian, 1 in the
    continuum)."""
    reach = int(math.ceil(h))
    offsets = np.array([p for p in itertools.product(range(-reach, reach + 1), repeat=dim) if any(p)], float)
    r_ij = -offsets  # x_i - x_j with x_i at the origin
    moment = -np.einsum("ij,ij->", r_ij, kernel_gradient(kernel, dim, r_ij, h)) / dim
    density = float(kernel_value(kernel, dim, np.r_[0.0, np.linalg.norm(offsets, axis=1)], h).sum())
    return density, float(moment)


def _solvers(ds) -> str:
    """The solvers the run resolved ``auto`` to: pressure/viscosity[/heat]."""
    num = json.loads(ds.attrs["numerics"])
    return "/".join(str(n) for n in (num["pressure"]["solver"], num["viscosity_solver"], num.get("heat_solver")) if n)


def measure(case: str, kernel: str, h: float) -> dict:
    scenario, metrics, tolerances = CASES[case]({"kernel": kernel, "h_over_dx": h, "threads": 1}, False)
    with OtherLoad() as other:
        ds = sphflow.run(scenario)
    row = {"case": case, "kernel": kernel, "h/dx": h, "status": ds.attrs["status"], "particles": int(ds.sizes["particle"]),
           "neighbours": neighbours_per_particle(scenario), "steps": int(ds.attrs["steps"]),
           "wall [s]": float(ds.attrs["wall_time_s"]), "other jobs' cores": round(other.cores, 2),
           "solvers": _solvers(ds)}
    row["particle-steps/s [M]"] = row["particles"] * row["steps"] / row["wall [s]"] / 1e6
    values = metrics(ds) if ds.attrs["status"] == "succeeded" else {}
    failed = [f"{name} {values[name]:.3g} > {tol:g}" for name, tol in tolerances.items()
              if name in values and not values[name] <= tol]
    row.update(values)
    if not values:
        row["within tolerance"] = "did not finish"
    else:
        row["within tolerance"] = ("no: " + "; ".join(failed)) if failed else ("yes" if tolerances else "no reference")
    return row


def write(rows: list[dict], header: str, points, stem: str = "kernel_support") -> None:
    RESULTS.mkdir(exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(RESULTS / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, keys)
        w.writeheader()
        w.writerows(rows)
    lines = [header, "", "The interior cubic lattice's moments (`lattice_moments`; 1 in the continuum):", "",
             "| kernel | h/dx | sum W | -sum r . grad W / 3 |", "|---|---|---|---|"]
    for kernel, h in points:
        density, moment = lattice_moments(kernel, h)
        lines.append(f"| {kernel} | {h:g} | {density:.4f} | {moment:.4f} |")
    lines.append("")
    for case in dict.fromkeys(r["case"] for r in rows):
        group = [r for r in rows if r["case"] == case]
        cols = [k for k in keys if any(k in r for r in group) and k != "case"]
        base = next((r for r in group if (r["kernel"], r["h/dx"]) == POINTS[0]), None)
        lines += [f"### {case}", "", "| " + " | ".join(cols + ["wall / default"]) + " |", "|" + "---|" * (len(cols) + 1)]
        for r in group:
            cells = [f"{r[k]:.4g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in cols]
            ratio = f"{r['wall [s]'] / base['wall [s]']:.2f}" if base else ""
            lines.append("| " + " | ".join(cells + [ratio]) + " |")
        lines.append("")
    (RESULTS / f"{stem}.md").write_text("\n".join(lines))


def _number(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--points", nargs="+", default=[f"{k}@{h:g}" for k, h in POINTS],
                        help="kernel@h_over_dx pairs (default: %(default)s)")
    parser.add_argument("--rewrite", action="store_true", help="rebuild the .md from the .csv (no runs)")
    args = parser.parse_args()
    points = [(p.split("@")[0], float(p.split("@")[1])) for p in args.points]
    if args.rewrite:
        header = (RESULTS / "kernel_support.md").read_text().split("\n", 1)[0]
        with open(RESULTS / "kernel_support.csv") as fh:
            rows = [{k: _number(v) for k, v in r.items() if v != ""} for r in csv.DictReader(fh)]
        write(rows, header, points)
        return
    # a run of some cases or points writes beside the full table, never over it
    stem = "kernel_support" if (args.cases, points) == (list(CASES), list(POINTS)) else "kernel_support_subset"
    rows = []
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for case in args.cases:
        sphflow.run(CASES[case]({"threads": 1}, True)[0])  # load (or compile) this case's code path
        for kernel, h in points:
            row = measure(case, kernel, h)
            rows.append(row)
            print(row, flush=True)
            write(rows, f"# Kernel support in 3D (`benchmarks/kernel_support.py`, {started}, one thread)", points, stem)


if __name__ == "__main__":
    main()
