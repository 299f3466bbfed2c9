"""What the heat model costs per step, and what an isothermal run pays for it being there.

    python benchmarks/heat_cost.py

The same melting scene (2D and 3D) is stepped with the heat model on (conduction,
ghost temperatures of the hot plate, J(T) every step) and off (``heat=False``: the same
Mendes-Dutra law at J_solid), for a fixed number of steps after a warm-up, alternating
the two a few times in one process so machine noise hits both alike. Reported: particle
steps per second of each and their ratio. (The step counts to a given time differ, since
J(T) changes the viscous limit; this measures the cost of a step.)
Writes ``benchmarks/results/heat_cost.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

from sphflow.fields import FLUID
RESULTS = Path(__file__).resolve().parent / "results"


def _rate(scenario, steps: int) -> float:
    from sphflow.runner import Simulation

    sim = Simulation(scenario)
    sim.advance(scenario.t_end, 20)  # warm-up (and compilation on the first call)
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        before = sim.steps
        sim.advance(scenario.t_end, steps - done)
        done += sim.steps - before
    return sim.state.n * done / (time.perf_counter() - t0)


def main() -> None:
    import numba

    from sphflow import scenes

    cases = [("2D box, H/dx = 40", dict(dim=2, dx=0.1 / 40)), ("3D box, H/dx = 16", dict(dim=3, dx=0.1 / 16))]
    lines = ["# Heat model cost per step", "",
             f"Melting scene, {numba.get_num_threads()} threads, particle-steps/s (median of 3 alternating runs).", "",
             "| case | fluid + wall particles | heat on | heat off | on / off |", "|---|---|---|---|---|"]
    for label, kw in cases:
        on, off = [], []
        for _ in range(3):
            for heat, out in ((True, on), (False, off)):
                s = scenes.melting(t_end=10.0, heat=heat, **kw)
                out.append(_rate(s, 400 if kw["dim"] == 3 else 1500))
        on_m, off_m = sorted(on)[1], sorted(off)[1]
        from sphflow.derived import derive
        from sphflow.particles import build_particles

        s = scenes.melting(**kw)
        st = build_particles(s, derive(s))
        lines.append(f"| {label} | {(st.kind == FLUID).sum():,} + {(st.kind != FLUID).sum():,} | {on_m / 1e6:.3f} M | {off_m / 1e6:.3f} M | {on_m / off_m:.2f} |")
        print(lines[-1], flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "heat_cost.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
