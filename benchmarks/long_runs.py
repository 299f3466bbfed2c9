"""Stress test: the built-in tank and dam break run far past their scene's end, per pressure solver.

    python benchmarks/long_runs.py                 # every case and solver
    python benchmarks/long_runs.py --cases tank    # one case

* ``tank``: the service tests' 10 x 10 particle water tank (0.02 m, dx = 0.002) at rest, to 2 s;
  ISPH also at the solver tolerance 1e-10 (does a tighter solve hold it?).
* ``tank_fine``: the same tank at dx = 0.001 (20 x 20), to 3 s.
* ``dam_break``: the dam_break scene (Martin & Moyce, a = 0.05715 m) to 1 s (the scene ends at
  0.243 s).

Each row: how the run ended (the engine's own failure message), its last time, and the largest
particle speed every 0.1 s. One thread, one invocation. Writes ``benchmarks/results/long_runs.md``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import sphflow

OUT = Path(__file__).resolve().parent / "results" / "long_runs.md"

CASES = {
    "tank": (lambda **kw: sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.002, t_end=2.0,
                                                     output_interval=0.1, threads=1, **kw),
             [{"pressure_solver": "wcsph"}, {"pressure_solver": "isph"},
              {"pressure_solver": "isph", "pressure_tolerance": 1e-10, "pressure_max_error": 1e-9},
              {"pressure_solver": "implicit_wcsph"}]),
    "tank_fine": (lambda **kw: sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.001, t_end=3.0,
                                                          output_interval=0.1, threads=1, **kw),
                  [{"pressure_solver": "wcsph"}, {"pressure_solver": "isph"}, {"pressure_solver": "implicit_wcsph"}]),
    "dam_break": (lambda **kw: sphflow.scenes.dam_break(t_end=1.0, output_interval=0.1, threads=1, **kw),
                  [{"pressure_solver": "wcsph"}, {"pressure_solver": "isph"}, {"pressure_solver": "implicit_wcsph"}]),
}


def run_row(build, settings) -> dict:
    s = build(**settings)
    with tempfile.TemporaryDirectory(prefix="long_runs-") as tmp:
        out = Path(tmp) / "run.nc"
        t0 = time.perf_counter()
        try:
            sphflow.run(s, out)
            ended = "reached t_end"
        except sphflow.SimulationError as e:  # the file keeps every frame written before
            ended = str(e)
        wall = time.perf_counter() - t0
        with sphflow.open_run(out) as ds:
            return {"settings": settings, "ended": ended, "wall": wall, "t_last": float(ds.time.values[-1]),
                    "speeds": ds.max_speed.values}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    args = ap.parse_args()
    lines = ["# Long runs of the built-in tank and dam break (benchmarks/long_runs.py)", "",
             "One thread, one invocation, compilation included in the first row of each solver.", ""]
    for case in args.cases:
        build, rows = CASES[case]
        lines += [f"## {case}", "", "| settings | ended | last frame t [s] | wall [s] | largest speed every 0.1 s [m/s] |",
                  "|---|---|---|---|---|"]
        for settings in rows:
            r = run_row(build, settings)
            speeds = " ".join(f"{v:.1e}" for v in r["speeds"])
            lines.append(f"| {r['settings']} | {r['ended']} | {r['t_last']:.2f} | {r['wall']:.1f} | {speeds} |")
            print(lines[-1], flush=True)
        lines.append("")
    OUT.write_text("\n".join(lines))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
