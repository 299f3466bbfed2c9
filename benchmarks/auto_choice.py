"""The automatic method choice against the named configurations, side by side in one invocation
(issue 32's must-show; docs/numerics.md).

    python benchmarks/auto_choice.py                  # both cases, every row
    python benchmarks/auto_choice.py --cases slump    # one case
    python benchmarks/auto_choice.py --rows defaults explicit

* ``slump``: a J = 1e4 Mendes-Dutra column (n = 0.5, tau0 = 98.1 Pa, K = 10 Pa s^0.5), 0.1 m
  high at dx = 0.005 (H/dx 20), the slump scene's stop rule; the deposit's height and
  half-width against the explicit WCSPH run's.
* ``dam_break``: a 1.5 m x 1.5 m water column in a 4 m tank, dx = 0.02, to 0.7 s; the front
  against Martin & Moyce (mean and largest |x / x_MM - 1|).

Rows: ``defaults`` (the scene as a user gets it: every numerics default and auto choice),
``explicit`` (explicit viscous step, WCSPH: the seed's stepping), ``implicit`` (implicit viscous
step, WCSPH), ``implicit_wcsph`` (implicit viscous step and implicit WCSPH pressure), ``isph``
(ISPH with the viscous step auto). One thread each, compilation excluded (each row runs briefly
first). Writes ``benchmarks/results/auto_choice.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import sphflow
from sphflow import validation
from sphflow.fields import fluid_mask

OUT = Path(__file__).resolve().parent / "results" / "auto_choice.md"

ROWS = {
    "defaults": {},
    "explicit": {"viscosity_solver": "explicit", "pressure_solver": "wcsph"},
    "implicit": {"viscosity_solver": "implicit", "pressure_solver": "wcsph"},
    "implicit_wcsph": {"viscosity_solver": "implicit", "pressure_solver": "implicit_wcsph"},
    "isph": {"pressure_solver": "isph"},
}
SLUMP_LAW = {"model": "mendes_dutra", "J": 1e4, "n": 0.5, "tau0": 98.1, "K": 10.0}
COLUMN = 1.5  # dam break column width and height [m]


def slump(**numerics):
    return sphflow.scenes.slump(column_height=0.1, dx=0.005, rheology=SLUMP_LAW, threads=1, **numerics)


def dam_break(**numerics):
    return sphflow.scenes.dam_break(column_width=COLUMN, column_height=COLUMN, tank_length=4.0, dx=0.02, t_end=0.7,
                                    output_interval=0.01, threads=1, **numerics)


def deposit(ds) -> dict:
    fluid = fluid_mask(ds)
    x = ds.x.values[-1, fluid]
    y = ds.y.values[-1, fluid]
    dx = float(json.loads(ds.attrs["scenario"])["dx"])
    return {"height": float(y.max()) + 0.5 * dx, "half_width": 0.5 * (float(x.max() - x.min()) + dx)}


def front(ds) -> dict:
    err = np.abs(validation.dam_break_front_errors(ds, COLUMN)[0])
    return {"front_mean": float(err.mean()), "front_max": float(err.max())}


CASES = {"slump": (slump, deposit), "dam_break": (dam_break, front)}


def measure(case: str, row: str) -> dict:
    build, metric = CASES[case]
    s = build(**ROWS[row])
    sphflow.run(s.model_copy(update={"t_end": s.t_end / 500, "output_interval": None, "stop_speed": None}))
    t0 = time.perf_counter()
    try:
        ds = sphflow.run(s)
    except sphflow.SimulationError as exc:
        return {"case": case, "row": row, "failed": str(exc)}
    wall = time.perf_counter() - t0
    numerics = json.loads(ds.attrs.get("numerics", "{}"))
    return {"case": case, "row": row, "wall_s": wall, "steps": int(ds.attrs["steps"]),
            "viscosity_solver": numerics.get("viscosity_solver", s.numerics.viscosity_solver),
            "pressure_solver": numerics.get("pressure", {}).get("solver", s.numerics.pressure_solver), **metric(ds)}


def report(results: list[dict]) -> str:
    lines = ["# The automatic choice against the named configurations (benchmarks/auto_choice.py)", "",
             "One invocation, one thread each, compilation excluded.", ""]
    for case in dict.fromkeys(r["case"] for r in results):
        mine = [r for r in results if r["case"] == case]
        ref = next((r for r in mine if r["row"] == "explicit" and "failed" not in r), None)
        keys = [k for k in mine[0] if k not in ("case", "row", "wall_s", "steps", "viscosity_solver",
                                                "pressure_solver", "failed")]
        lines += [f"## {case}", "", "| row | viscosity | pressure | steps | wall [s] | explicit / row | "
                  + " | ".join(keys) + " |", "|---|---|---|---|---|---|" + "---|" * len(keys)]
        for r in mine:
            if "failed" in r:
                lines.append(f"| {r['row']} | failed: {r['failed']} |")
                continue
            speed = f"{ref['wall_s'] / r['wall_s']:.1f}x" if ref else ""
            vals = []
            for k in keys:
                v = r[k]
                rel = f" ({100 * (v / ref[k] - 1):+.2f} %)" if ref and case == "slump" else ""
                vals.append(f"{v:.4g}{rel}" if case == "slump" else f"{100 * v:.1f} %")
            lines.append(f"| {r['row']} | {r['viscosity_solver']} | {r['pressure_solver']} | {r['steps']:,} | "
                         f"{r['wall_s']:.2f} | {speed} | " + " | ".join(vals) + " |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--rows", nargs="*", default=list(ROWS), choices=list(ROWS))
    args = ap.parse_args()
    results = []
    for case in args.cases:
        for row in args.rows:
            if case == "slump" and row == "isph":
                continue  # ISPH is not validated on viscoplastic slumps (docs/numerics.md)
            results.append(measure(case, row))
            print(results[-1], flush=True)
    text = report(results)
    OUT.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
