"""First benchmark (issue 2): Poiseuille error against wall time, dam-break throughput.

    python benchmarks/first_benchmark.py            # full: 3 resolutions x 3 kernels, 5k and 50k dam breaks
    python benchmarks/first_benchmark.py --quick    # smaller sizes, a minute or two

Writes ``benchmarks/results/first_benchmark.md`` (tables) and ``.csv`` files, and prints
the tables. Wall times exclude compilation: every configuration is run once briefly
before it is timed. Throughput is particle-steps per second, all particles (fluid and
wall) counted, as the C++ peers count them.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import time
from pathlib import Path

import numba
import numpy as np

import sphflow
from sphflow.analytic import poiseuille_startup
from sphflow.fields import fluid_mask
from sphflow.engine.kernels import KERNELS

RESULTS = Path(__file__).resolve().parent / "results"


def poiseuille_case(n_across: int, kernel: str, t_end: float) -> dict:
    width, body_force, nu = 1e-3, 1e-4, 1e-6
    s = sphflow.scenes.poiseuille(width=width, dx=width / n_across, body_force=body_force, kernel=kernel,
                                  t_end=t_end, output_interval=t_end)
    sphflow.run(s.model_copy(update={"t_end": t_end / 1000, "output_interval": None}))  # compile / warm
    t0 = time.perf_counter()
    ds = sphflow.run(s)
    wall = time.perf_counter() - t0
    f = fluid_mask(ds)
    y, u = ds.y.values[-1, f], ds.vx.values[-1, f]
    u_ref = poiseuille_startup(y, float(ds.time[-1]), width, body_force, nu)
    err = float(np.sqrt(np.sum((u - u_ref) ** 2) / np.sum(u_ref**2)))
    n = ds.sizes["particle"]
    steps = int(ds.attrs["steps"])
    return dict(case="poiseuille", kernel=kernel, n_across=n_across, particles=n, steps=steps,
                wall_s=round(wall, 3), l2_error=err, particle_steps_per_s=round(n * steps / wall))


def dam_break_throughput(per_column_width: int, threads: int, sim_time: float) -> dict:
    a = 0.05715
    s = sphflow.scenes.dam_break(column_width=a, dx=a / per_column_width, t_end=sim_time,
                                 output_interval=sim_time, threads=threads)
    sphflow.run(s.model_copy(update={"t_end": sim_time / 50, "output_interval": None}))  # compile / warm
    t0 = time.perf_counter()
    ds = sphflow.run(s)
    wall = time.perf_counter() - t0
    n = ds.sizes["particle"]
    steps = int(ds.attrs["steps"])
    return dict(case="dam_break_2d", particles=n, threads=threads, steps=steps, sim_time_s=sim_time,
                wall_s=round(wall, 3), particle_steps_per_s=round(n * steps / wall),
                sim_s_per_wall_s=round(sim_time / wall, 5))


def dam_break_front(kernel: str, per_column_width: int) -> dict:
    """Martin & Moyce front error (largest |Z_sph / Z_ref - 1| over their table) per kernel."""
    from sphflow.analytic import martin_moyce_front

    a, g = 0.05715, 9.81
    s = sphflow.scenes.dam_break(column_width=a, dx=a / per_column_width, kernel=kernel, output_interval=0.005)
    t0 = time.perf_counter()
    ds = sphflow.run(s)
    wall = time.perf_counter() - t0
    f = fluid_mask(ds)
    ref = martin_moyce_front()
    front = np.interp(ref[:, 0], ds.time.values * np.sqrt(2 * g / a), ds.x.values[:, f].max(axis=1) / a)
    rel = front / ref[:, 1] - 1
    return dict(case="dam_break_front", kernel=kernel, per_column_width=per_column_width,
                particles=ds.sizes["particle"], steps=int(ds.attrs["steps"]), wall_s=round(wall, 3),
                max_front_error=float(np.abs(rel).max()), mean_front_error=float(rel.mean()))


def compile_times() -> dict:
    """Wall time of a tiny run in a fresh process, with an empty and with a warm disk cache."""
    import subprocess
    import sys
    import tempfile

    code = ("import time; t = time.perf_counter(); import sphflow; "
            "sphflow.run(sphflow.scenes.dam_break(column_width=0.03, dx=0.005, t_end=0.002)); "
            "print(time.perf_counter() - t)")
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold_s", "warm_s"):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            out[label] = round(float(res.stdout.strip().splitlines()[-1]), 2)
    return out


def table(rows: list[dict], keys: list[str]) -> str:
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = []
        for k in keys:
            v = r[k]
            if isinstance(v, float) and k.endswith("error"):
                cells.append(f"{v:.3e}")
            elif isinstance(v, int):
                cells.append(f"{v:,}")
            else:
                cells.append(str(v))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    RESULTS.mkdir(exist_ok=True)
    resolutions = (10, 20, 40) if args.quick else (20, 40, 80)
    pois = [poiseuille_case(n, k, t_end=1.0) for k in KERNELS for n in resolutions]
    sizes = (45, 100) if args.quick else (45, 150)  # ~5.8k and ~28k / ~51k particles
    dam = [dam_break_throughput(p, th, sim_time=0.05 if p < 100 else 0.02) for p in sizes for th in (1, 2)]
    fronts = [dam_break_front(k, 20) for k in KERNELS]
    compile_s = compile_times()
    write_csv(RESULTS / "first_benchmark_poiseuille.csv", pois)
    write_csv(RESULTS / "first_benchmark_dam_break.csv", dam)
    write_csv(RESULTS / "first_benchmark_dam_break_front.csv", fronts)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, numba {numba.__version__} ({numba.threading_layer()})"
    text = (
        f"# First benchmark ({'quick' if args.quick else 'full'} mode)\n\nMachine: {machine}\n\n"
        "## Poiseuille (1 mm, nu = 1e-6 m2/s, F = 1e-4 m/s2, t = 1 s, h = 3 dx): error against wall time\n\n"
        + table(pois, ["kernel", "n_across", "particles", "steps", "wall_s", "l2_error", "particle_steps_per_s"])
        + "\n\n## 2D dam break throughput (all particles counted)\n\n"
        + table(dam, ["particles", "threads", "steps", "wall_s", "particle_steps_per_s", "sim_s_per_wall_s"])
        + "\n\n## Dam break front against Martin & Moyce (a / dx = 20), per kernel\n\n"
        + table(fronts, ["kernel", "particles", "steps", "wall_s", "max_front_error", "mean_front_error"])
        + f"\n\n## Numba compilation (tiny dam break in a fresh process)\n\n"
        f"empty disk cache: {compile_s['cold_s']} s; warm cache: {compile_s['warm_s']} s\n"
    )
    (RESULTS / "first_benchmark.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
