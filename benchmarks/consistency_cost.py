"""Cost per step of the consistency options (issue 13), side by side in one process.

    python benchmarks/consistency_cost.py [--rounds 3] [--quick]

For each scene it builds one simulation per option set (plain; the kernel correction; the
geometric pair viscosity; both), warms each up (compilation excluded), then times a fixed
number of steps of each in turn, round after round, so machine noise falls on all alike.
Reported: particle-steps per second, median over the rounds, and the ratio to plain.
Writes ``benchmarks/results/consistency_cost.md``.

Scenes: the 2D dam break at dx = a/40 (Newtonian, explicit), the 2D slump at H/dx = 20
(Bingham, explicit viscous limit), and a Poiseuille channel at 40 across with the implicit
viscous step (the corrected pair factor in its matrix-free product).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import sphflow
from sphflow.runner import Simulation

RESULTS = Path(__file__).resolve().parent / "results"
A = 0.05715
T_BIG = 1e9
OPTIONS = {
    "plain": {},
    "kernel_correction": {"kernel_correction": True},
    "geometric": {"viscosity_mean": "geometric"},
    "both": {"kernel_correction": True, "viscosity_mean": "geometric"},
}
SCENES = {
    "dam_break_2d": (lambda o, q: sphflow.scenes.dam_break(dx=A / (16 if q else 40), **o), 1000),
    "slump_2d": (lambda o, q: sphflow.scenes.slump(dx=0.1 / (10 if q else 20), **o), 1000),
    "poiseuille_implicit": (lambda o, q: sphflow.scenes.poiseuille(width=1e-3, dx=1e-3 / (20 if q else 40),
                                                                   viscosity_solver="implicit", **o), 300),
}


def _steps(sim, n):
    done = 0
    while done < n:
        before = sim.steps
        status, row = sim.advance(T_BIG, n - done)
        if sim.steps == before or status not in (0, 1):
            raise RuntimeError(f"advance stopped with status {status} (row {row})")
        done += sim.steps - before


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    lines = ["# Cost per step of the consistency options", "",
             f"{args.rounds} rounds, each option in turn per round; particle-steps/s, median; ratio to plain.", "",
             "| scene | particles | " + " | ".join(OPTIONS) + " |", "|---|---|" + "---|" * len(OPTIONS)]
    for scene, (build, steps) in SCENES.items():
        steps = steps // 10 if args.quick else steps
        sims = {}
        for name, opts in OPTIONS.items():
            sims[name] = Simulation(build(opts, args.quick))
            _steps(sims[name], 10)  # compiles on the first
        rates = {name: [] for name in OPTIONS}
        for _ in range(args.rounds):
            for name, sim in sims.items():
                t0 = time.perf_counter()
                _steps(sim, steps)
                rates[name].append(sim.state.n * steps / (time.perf_counter() - t0))
        med = {name: statistics.median(r) for name, r in rates.items()}
        cells = [f"{med[n]:,.0f} ({med[n] / med['plain']:.2f})" for n in OPTIONS]
        lines.append(f"| {scene} | {sims['plain'].state.n:,} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "consistency_cost.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
