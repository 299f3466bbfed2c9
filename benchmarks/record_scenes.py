"""Record a few short runs of the built-in scenes into a folder, for benchmarks/compare_trajectories.py
between two code versions (run it with each tree on PYTHONPATH; one thread, so the reductions match):

    NUMBA_NUM_THREADS=1 PYTHONPATH=/old/tree python benchmarks/record_scenes.py /tmp/rec/old
    NUMBA_NUM_THREADS=1 python benchmarks/record_scenes.py /tmp/rec/new [RUN ...]
    python benchmarks/compare_trajectories.py /tmp/rec/old /tmp/rec/new --ignore-attributes scenario,numerics,numerics_choice

The runs name the methods they take (explicit or implicit viscous step, WCSPH, ISPH, implicit
WCSPH), so both versions run the same method whatever their defaults.
"""

from __future__ import annotations

import sys
from pathlib import Path

import sphflow

A = 0.05715
STIFF = {"model": "mendes_dutra", "J": 1e4, "n": 0.5, "tau0": 98.1, "K": 10.0}
RUNS = {
    "dam_break_wcsph": lambda: sphflow.scenes.dam_break(column_width=A, dx=A / 10, t_end=0.1, output_interval=0.02,
                                                         viscosity_solver="explicit", pressure_solver="wcsph"),
    "dam_break_isph": lambda: sphflow.scenes.dam_break(column_width=A, dx=A / 10, t_end=0.1, output_interval=0.02,
                                                        viscosity_solver="explicit", pressure_solver="isph"),
    "dam_break_implicit_wcsph": lambda: sphflow.scenes.dam_break(column_width=A, dx=A / 10, t_end=0.1,
                                                                  output_interval=0.02, viscosity_solver="implicit",
                                                                  pressure_solver="implicit_wcsph"),
    "poiseuille": lambda: sphflow.scenes.poiseuille(width=1e-3, dx=5e-5, body_force=1e-4, t_end=0.2,
                                                     output_interval=0.05, viscosity_solver="explicit",
                                                     pressure_solver="wcsph"),
    "slump_explicit": lambda: sphflow.scenes.slump(dx=0.01, rheology=STIFF, t_end=0.05, output_interval=0.01,
                                                   viscosity_solver="explicit", pressure_solver="wcsph"),
    "slump_implicit": lambda: sphflow.scenes.slump(dx=0.01, rheology=STIFF, t_end=0.2, output_interval=0.05,
                                                   viscosity_solver="implicit", pressure_solver="wcsph"),
    "melting_heat": lambda: sphflow.scenes.melting(dx=0.01, t_end=0.05, output_interval=0.01,
                                                   viscosity_solver="explicit", pressure_solver="wcsph"),
    "hydrostatic_3d": lambda: sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.004, dim=3, t_end=0.05,
                                                         output_interval=0.01, viscosity_solver="explicit",
                                                         pressure_solver="wcsph"),
}


def main() -> None:
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    for name in sys.argv[2:] or RUNS:
        sphflow.run(RUNS[name](), output=out / f"{name}.nc")
        print(name, flush=True)


if __name__ == "__main__":
    main()
