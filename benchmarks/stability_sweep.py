"""Stability stress test (issue 3): Mendes-Dutra from a runny liquid to a nearly rigid solid.

    python benchmarks/stability_sweep.py            # full: J x n x 2 resolutions x 2 sound speeds x 2 scenes
    python benchmarks/stability_sweep.py --quick    # one resolution and sound speed, smaller step budget

Sweeps J over {0, 1, 10, 100, 1e3, 1e4} and n over {0.2, 0.5, 1.0} on a slump (column of
height H = 0.1 m) and on a dam break, the law in its jump-number form with the scales
shear rate ``sqrt(g/H)`` and yield stress ``0.1 rho g H``. Every point runs under a step
budget; a point that cannot finish within it says so. For every point it records: the
outcome and its reason, steps, wall time, the smallest time step and its limit, the
steps each limit governed, the largest density deviation, the fluid-mass error (fluid
particles lost from a frame), the largest change of the fluid volume sum(m/rho), and the
energy budget (kinetic + potential + viscous dissipation integrated over the frames,
against the initial energy). Writes ``benchmarks/results/stability_sweep.csv``, ``.md``
and a picture ``stability_sweep.png`` (steps to finish per (J, n), per case).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import sphflow
from sphflow.fields import fluid_mask

RESULTS = Path(__file__).resolve().parent / "results"
JS = (0.0, 1.0, 10.0, 100.0, 1e3, 1e4)
NS = (0.2, 0.5, 1.0)
H = 0.1
G = 9.81
RHO0 = 1000.0


def rheology(j: float, n: float, height: float) -> dict:
    gamma_s = math.sqrt(G / height)
    tau0 = 0.1 * RHO0 * G * height
    return {"model": "mendes_dutra", "J": j, "n": n, "shear_rate_scale": gamma_s, "viscosity_scale": tau0 / gamma_s}


SOLVER = "explicit"  # numerics.viscosity_solver of the sweep (--solver)


def scenario(scene: str, j: float, n: float, per_height: int, mach: float, budget: int) -> sphflow.Scenario:
    numerics = dict(mach=mach, max_steps=budget, viscosity_solver=SOLVER)
    if scene == "slump":
        return sphflow.scenes.slump(column_width=H, column_height=H, dx=H / per_height,
                                    rheology=rheology(j, n, H), t_end=0.6, output_interval=0.02, **numerics)
    a = H / 2  # dam-break column a wide and 2a = H high
    return sphflow.scenes.dam_break(column_width=a, dx=H / per_height, rheology=rheology(j, n, H), t_end=0.15,
                                    output_interval=0.01, **numerics)


def energy_budget(ds, s: sphflow.Scenario) -> float:
    """(E_kin + E_pot + viscous dissipation so far) / E_0 - 1 at the last frame.

    Dissipation rate per unit volume of a generalised Newtonian fluid: S : grad v = eta |D|^2
    (with |D| = sqrt(tr(D D)/2)), summed over the fluid with V = m / rho and integrated
    over the frames with the trapezoid rule. Artificial viscosity and the work of
    compression are not in it, so the residual bounds those too.
    """
    f = fluid_mask(ds)
    m = ds.mass.values[f]
    up = "z" if "z" in ds else "y"
    g = float(np.linalg.norm(s.body_force()))
    e_pot = g * (ds[up].values[:, f] * m).sum(axis=1)
    e_kin = ds.kinetic_energy.values
    vol = m / ds.density.values[:, f]
    rate = (vol * ds.viscosity.values[:, f] * ds.shear_rate.values[:, f] ** 2).sum(axis=1)
    t = ds.time.values
    dissipated = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    e0 = e_kin[0] + e_pot[0]
    return float((e_kin[-1] + e_pot[-1] + dissipated[-1]) / e0 - 1.0)


def fluid_mass_error(ds, s: sphflow.Scenario) -> float:
    """Largest relative loss of fluid mass over the frames.

    Particle masses are constants of the method, so the mass a frame holds is that of the
    fluid particles still in it: finite position, velocity and density, inside the domain.
    (Comparing the constant ``mass`` column with itself, as before, could never fail.)
    """
    f = fluid_mask(ds)
    lo, hi = np.array(s.domain.lo), np.array(s.domain.hi)
    axes = ("x", "y", "z")[: s.dim]
    pos = np.stack([ds[a].values for a in axes], axis=-1)
    present = f & np.all((pos >= lo) & (pos <= hi), axis=-1)
    present &= np.all(np.isfinite(np.stack([ds[v].values for v in ("vx", "vy", "density")], -1)), axis=-1)
    m = ds.mass.values
    mass0 = m[f].sum()
    return float(np.abs((m * present).sum(axis=1) - mass0).max() / mass0)


def fluid_volume_change(ds) -> float:
    """Largest ``|V / V0 - 1|`` of the fluid volume ``sum(m / rho)`` over the frames (weak compressibility)."""
    f = fluid_mask(ds)
    with np.errstate(invalid="ignore", divide="ignore"):
        volume = (ds.mass.values[f] / ds.density.values[:, f]).sum(axis=1)
    return float(np.nanmax(np.abs(volume / volume[0] - 1.0))) if np.isfinite(volume).any() else float("nan")


def run_point(scene, j, n, per_height, mach, budget) -> dict:
    s = scenario(scene, j, n, per_height, mach, budget)
    row = dict(scene=scene, J=j, n=n, per_height=per_height, mach=mach)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.nc"
        t0 = time.perf_counter()
        reached = None
        try:
            sphflow.run(s, output=path)
            outcome = "finished"
            reason = None
        except sphflow.SimulationError as err:
            outcome = "budget" if err.limit == "max_steps" else "failed"
            reason = err.reason
            reached = err.time
        wall = time.perf_counter() - t0
        ds = sphflow.open_run(path)
    a = ds.attrs
    if reason is None:
        rest = float(a.get("stopped_at_rest_s", -1.0))
        reason = f"stopped at rest at t = {rest:.3g} s" if rest >= 0 else "reached t_end"
    f = fluid_mask(ds)
    nonfinite = not all(np.all(np.isfinite(ds[v].values)) for v in ("x", "y", "vx", "vy", "density"))
    row.update(
        outcome=outcome, reason=reason, nan=nonfinite, steps=int(a["steps"]), wall_s=round(wall, 2),
        sim_time_s=float(ds.time.values[-1]) if reached is None else reached,
        # the cost that implicit viscosity will have to cut: wall seconds per simulated second
        wall_per_sim_s=round(wall / max(float(ds.time.values[-1]) if reached is None else reached, 1e-12), 1), smallest_dt_s=float(a["smallest_dt_s"]),
        smallest_dt_limit=a["smallest_dt_limit"],
        **{f"steps_{k}": int(a[f"steps_limited_by_{k}"]) for k in ("sound", "viscous", "force")},
        implicit_steps=int(a.get("implicit_viscous_steps", 0)),
        cg_iterations_per_step=float(a.get("implicit_viscous_iterations_per_step", 0.0)),
        max_density_deviation=float(np.abs(ds.density.values[:, f] / RHO0 - 1).max()),
        mass_error=fluid_mass_error(ds, s),
        volume_change=fluid_volume_change(ds),
        energy_residual=energy_budget(ds, s) if ds.sizes["time"] > 1 else float("nan"),
        particles=ds.sizes["particle"],
    )
    return row


def picture(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = sorted({(r["scene"], r["per_height"], r["mach"]) for r in rows})
    scenes = sorted({c[0] for c in cases})
    per_scene = max(sum(c[0] == sc for c in cases) for sc in scenes)
    fig, axes = plt.subplots(len(scenes), per_scene, figsize=(3.3 * per_scene, 3.0 * len(scenes)), squeeze=False)
    slots = [axes[scenes.index(c[0]), [d for d in cases if d[0] == c[0]].index(c)] for c in cases]
    image = None
    for ax, case in zip(slots, cases):
        grid = np.full((len(NS), len(JS)), np.nan)
        for r in rows:
            if (r["scene"], r["per_height"], r["mach"]) == case:
                value = math.log10(max(r["steps"], 1))
                grid[NS.index(r["n"]), JS.index(r["J"])] = value if r["outcome"] == "finished" else np.nan
        image = ax.imshow(grid, origin="lower", cmap="viridis", vmin=2, vmax=6, aspect="auto")
        for r in rows:
            if (r["scene"], r["per_height"], r["mach"]) == case:
                mark = {"finished": "", "budget": "B", "failed": "X"}[r["outcome"]]
                ax.text(JS.index(r["J"]), NS.index(r["n"]), mark, ha="center", va="center", color="red")
        ax.set_xticks(range(len(JS)), [f"{j:g}" for j in JS], fontsize=7)
        ax.set_yticks(range(len(NS)), [f"{n:g}" for n in NS])
        ax.set_xlabel("J")
        ax.set_ylabel("n")
        ax.set_title(f"{case[0]}, H/dx={case[1]}, M={case[2]}", fontsize=8)
    fig.suptitle("log10(steps) to finish; B: step budget exhausted, X: failed", fontsize=9)
    fig.tight_layout()
    fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.8, label="log10(steps)")
    fig.savefig(path, dpi=120)


SHOW = ["scene", "per_height", "mach", "n", "J", "outcome", "steps", "wall_s", "sim_time_s", "wall_per_sim_s",
        "smallest_dt_s", "smallest_dt_limit", "steps_sound", "steps_viscous", "steps_force", "cg_iterations_per_step", "max_density_deviation",
        "mass_error", "volume_change", "energy_residual", "nan"]


def _key(row: dict) -> tuple:
    return (row["scene"], int(row["per_height"]), float(row["mach"]), float(row["n"]), float(row["J"]))


def _read_rows(path: Path) -> list[dict]:
    """Rows of an earlier (possibly interrupted) run, numbers parsed back."""
    if not path.exists():
        return []
    rows = []
    for r in csv.DictReader(path.open()):
        for k, v in r.items():
            if k in ("scene", "outcome", "reason", "smallest_dt_limit"):
                continue
            r[k] = v == "True" if k == "nan" else (int(v) if k.startswith("steps") or k in ("per_height", "particles")
                                                   else float(v))
        rows.append(r)
    return rows


def cost_table(rows: list[dict]) -> list[str]:
    """Wall seconds per simulated second at J = 1e4 against J = 10, per case and n."""
    lines = ["| scene | per_height | mach | n | wall/sim s at J=10 | at J=1e4 | ratio | J=1e4 outcome |", "|" + "---|" * 8]
    by = {_key(r): r for r in rows}
    for (scene, ph, mach, n, j), r10 in sorted(by.items()):
        r4 = by.get((scene, ph, mach, n, 1e4))
        if j != 10.0 or r4 is None:
            continue
        ratio = r4["wall_per_sim_s"] / max(r10["wall_per_sim_s"], 1e-9)
        lines.append(f"| {scene} | {ph} | {mach:g} | {n:g} | {r10['wall_per_sim_s']:.3g} | {r4['wall_per_sim_s']:.3g} "
                     f"| {ratio:.0f}x | {r4['outcome']} |")
    return lines


def write_report(rows: list[dict], budget: int, mode: str) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))  # rows resumed from an older CSV may lack a column
    with (RESULTS / "stability_sweep.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(SHOW) + " |", "|" + "---|" * len(SHOW)]
    for r in rows:
        cells = [r.get(k, "") for k in SHOW]
        lines.append("| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in cells) + " |")
    nan = sum(bool(r["nan"]) for r in rows)
    worst_mass = max(r["mass_error"] for r in rows)
    outcomes = {o: sum(r["outcome"] == o for r in rows) for o in ("finished", "budget", "failed")}
    (RESULTS / "stability_sweep.md").write_text(
        f"# Stability sweep ({mode}; step budget {budget:,}; {len(rows)} points)\n\n"
        f"Outcomes: {outcomes}; points with NaN: {nan}; largest fluid-mass error: {worst_mass:.1e}.\n\n"
        "## Cost of stiffness: J = 10 to J = 1e4\n\n" + "\n".join(cost_table(rows)) +
        "\n\n## Every point\n\n" + "\n".join(lines) + "\n"
    )
    picture(rows, RESULTS / "stability_sweep.png")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--resume", action="store_true", help="keep the points of an interrupted run and do the rest")
    ap.add_argument("--solver", choices=("explicit", "implicit", "auto"), default="explicit",
                    help="numerics.viscosity_solver; other than explicit, results go to results/implicit/ (or auto/)")
    args = ap.parse_args()
    global RESULTS, SOLVER
    SOLVER = args.solver
    if args.solver != "explicit":
        RESULTS = RESULTS / args.solver
    if args.quick:  # quick results never overwrite the full ones
        RESULTS = RESULTS / "quick"
    RESULTS.mkdir(parents=True, exist_ok=True)
    resolutions = (10,) if args.quick else (10, 20)
    machs = (0.1,) if args.quick else (0.1, 0.05)
    budget = 30_000 if args.quick else 100_000
    mode = "quick" if args.quick else "full"
    rows = _read_rows(RESULTS / "stability_sweep.csv") if args.resume else []
    done = {_key(r) for r in rows}
    for scene, per_height, mach, n, j in itertools.product(("slump", "dam_break"), resolutions, machs, NS, JS):
        if (scene, per_height, mach, n, j) in done:
            continue
        row = run_point(scene, j, n, per_height, mach, budget)
        rows.append(row)
        print(f"{scene:9s} H/dx={per_height} M={mach} n={n} J={j:g}: {row['outcome']} ({row['steps']} steps, "
              f"{row['wall_s']} s, dt_min {row['smallest_dt_s']:.2e} {row['smallest_dt_limit']}, "
              f"drho {row['max_density_deviation']:.3f}, E {row['energy_residual']:+.3f})", flush=True)
        write_report(rows, budget, mode)  # after every point: an interrupted sweep keeps what it did
    print((RESULTS / "stability_sweep.md").read_text())


if __name__ == "__main__":
    main()
