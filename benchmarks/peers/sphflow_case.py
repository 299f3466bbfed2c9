"""sphflow on the peers' scenes, one run per process, for run_peers.py (sphflow venv python).

    python sphflow_case.py dam_break --dx 0.025 --tf 0.3 --threads 1
    python sphflow_case.py poiseuille --n-across 60 --tf 20 --threads 1

The scenes are PySPH's examples in PySPH's units: a 1 m x 2 m water column in a tank
4 m long with walls 4 m high (dam_break_2d), and a 1 m channel 0.4 m long with
rho0 = 1, nu = 0.01 m2/s, F = 1e-5 m/s2 (poiseuille, Re = 0.0125). sphflow's own
numerics (its defaults) are used. Prints one line ``RESULT {json}``; ``solve_s`` is
the wall time of the run after a short in-process warm-up run (compilation excluded).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import sphflow
from sphflow.analytic import poiseuille_startup
from sphflow.fields import fluid_mask
from sphflow.spec import Newtonian

A, H, L = 1.0, 2.0, 4.0                   # dam break: column width, height, tank length [m]
W, LX, RHO, NU, F = 1.0, 0.4, 1.0, 0.01, 1e-5  # poiseuille: width, periodic length, rho0, nu, body force


def scene(args):
    if args.case == "dam_break":
        return sphflow.scenes.dam_break(column_width=A, column_height=H, tank_length=L, dx=args.dx,
                                        t_end=args.tf, output_interval=args.tf, threads=args.threads)
    dx = W / args.n_across
    return sphflow.scenes.poiseuille(width=W, dx=dx, body_force=F, rho0=RHO,
                                     rheology=Newtonian(viscosity=NU * RHO), columns=round(LX / dx),
                                     t_end=args.tf, output_interval=args.tf, threads=args.threads)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("case", choices=["dam_break", "poiseuille"])
    ap.add_argument("--dx", type=float, default=0.025)
    ap.add_argument("--n-across", type=int, default=60)
    ap.add_argument("--tf", type=float, required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-warm", action="store_true", help="skip the in-process warm-up run")
    args = ap.parse_args()
    s = scene(args)
    if not args.no_warm:
        sphflow.run(s.model_copy(update={"t_end": args.tf / 100, "output_interval": None}))
    t0 = time.perf_counter()
    ds = sphflow.run(s)
    solve = time.perf_counter() - t0
    fluid = fluid_mask(ds)
    out = dict(code="sphflow", case=args.case, particles=int(ds.sizes["particle"]), fluid=int(fluid.sum()),
               steps=int(ds.attrs["steps"]), t=float(ds.time[-1]), solve_s=solve)
    if args.case == "dam_break":
        x0 = ds.x.values[0, fluid]
        out.update(front_x=float(ds.x.values[-1, fluid].max()), x0_min=float(x0.min()), x0_max=float(x0.max()))
    else:
        y, u = ds.y.values[-1, fluid], ds.vx.values[-1, fluid]
        u_ref = poiseuille_startup(y, out["t"], W, F, NU)
        out["l2_error"] = float(np.sqrt(np.sum((u - u_ref) ** 2) / np.sum(u_ref**2)))
    print("RESULT " + json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
