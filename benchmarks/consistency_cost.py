"""Cost per step of the consistency options (issue 13), side by side in one process.

    python benchmarks/consistency_cost.py [--rounds 3] [--quick] [--channel]

For each scene it builds one simulation per option set (plain; the kernel correction; the
correction in the velocity gradient only; the gradient of a quadratic fit; the geometric
pair viscosity; both), warms each
up (compilation excluded), then times a fixed number of steps of each in turn, round after
round, so machine noise falls on all alike.
Reported: particle-steps per second, median over the rounds, and the ratio to plain.
Writes ``benchmarks/results/consistency_cost.md``.

Scenes: the 2D dam break at dx = a/40 (Newtonian, explicit), the 2D slump at H/dx = 20
(Bingham, explicit viscous limit), and a Poiseuille channel at 40 across with the implicit
viscous step (the corrected pair factor in its matrix-free product; the quadratic fit is
refused there, "-" in the table).

``--channel``: instead, the Mendes-Dutra J = 10 channel at 40 across (explicit) with its
defaults (the kernel correction and the pair shear rate, a law evaluation per pair), the
correction with the geometric mean, and the defaults before (plain kernel, geometric);
writes ``benchmarks/results/consistency_cost_channel.md``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from pydantic import ValidationError

import sphflow
from sphflow.runner import Simulation

RESULTS = Path(__file__).resolve().parent / "results"
A = 0.05715
T_BIG = 1e9
OPTIONS = {
    "plain": {},
    "kernel_correction": {"kernel_correction": True},
    "gradient_only": {"kernel_correction": "gradient"},
    "quadratic": {"kernel_correction": "quadratic"},
    "geometric": {"viscosity_mean": "geometric"},
    "both": {"kernel_correction": True, "viscosity_mean": "geometric"},
}
TAU0 = 1e-3
MD_J10 = {"model": "mendes_dutra", "J": 10.0, "n": 0.5, "shear_rate_scale": 0.1, "viscosity_scale": TAU0 / 0.1}
CHANNEL_OPTIONS = {
    "before": {"kernel_correction": False, "viscosity_mean": "geometric"},
    "correction_geometric": {"viscosity_mean": "geometric"},
    "default": {},
}
CHANNEL_SCENES = {
    "md_j10_channel": (lambda o, q: sphflow.scenes.poiseuille(
        width=1e-3, dx=1e-3 / (20 if q else 40), body_force=2 * 2.5 * TAU0 / (1000.0 * 1e-3), rheology=MD_J10, **o),
        2000),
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
    ap.add_argument("--channel", action="store_true", help="the yield-stress channel's options instead")
    args = ap.parse_args()
    options = CHANNEL_OPTIONS if args.channel else OPTIONS
    base = next(iter(options))
    lines = ["# Cost per step of the consistency options", "",
             f"{args.rounds} rounds, each option in turn per round; particle-steps/s, median; ratio to {base}.", "",
             "| scene | particles | " + " | ".join(options) + " |", "|---|---|" + "---|" * len(options)]
    for scene, (build, steps) in (CHANNEL_SCENES if args.channel else SCENES).items():
        steps = steps // 10 if args.quick else steps
        sims = {}
        for name, opts in options.items():
            try:
                sims[name] = Simulation(build(opts, args.quick))
            except ValidationError:  # an option this scene refuses
                continue
            _steps(sims[name], 10)  # compiles on the first
        rates = {name: [] for name in sims}
        for _ in range(args.rounds):
            for name, sim in sims.items():
                t0 = time.perf_counter()
                _steps(sim, steps)
                rates[name].append(sim.state.n * steps / (time.perf_counter() - t0))
        med = {name: statistics.median(r) for name, r in rates.items()}
        cells = [f"{med[n]:,.0f} ({med[n] / med[base]:.2f})" if n in med else "-" for n in options]
        lines.append(f"| {scene} | {sims[base].state.n:,} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    RESULTS.mkdir(exist_ok=True)
    name = "consistency_cost_channel.md" if args.channel else "consistency_cost.md"
    (RESULTS / name).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
