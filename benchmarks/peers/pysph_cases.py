"""PySPH's own examples, run headless for benchmarks/peers/run_peers.py (peers venv python).

    python pysph_cases.py dam_break [PySPH options: --scheme edac --dx 0.025 --tf 0.3 --openmp -d DIR ...]
    python pysph_cases.py poiseuille [--tf 20 --openmp -d DIR ...]

Two changes to the examples, nothing else:
* dam_break_2d builds its particle arrays with the module's h = 1.3 * 0.03 and
  m = 0.03**2 * rho0 whatever --dx says; here h and m follow --dx (h = hdx dx,
  m = dx^2 rho0), so the resolution is really the one asked for.
* post_process (matplotlib plots) is not run: only the solve is benchmarked.

Prints one line ``RESULT {json}``: particle counts, steps (the solver's iteration
count), the final time, ``solve_s`` (wall time of solve(), after setup and the
Cython/C compilation, which PySPH caches under ~/.pysph) and, for the dam break,
the largest fluid x (surge front), for the Poiseuille the fluid's y and u.
"""

import json
import sys
import time


def run(app, case: str) -> None:
    app.setup()
    fluid = {pa.name: pa for pa in app.particles}["fluid"]
    x0 = fluid.x[fluid.tag == 0]
    t0 = time.perf_counter()
    app.solve()
    solve = time.perf_counter() - t0
    real = fluid.tag == 0  # periodic copies (the Poiseuille's ghosts) are not particles of the problem
    out = dict(code="pysph", case=case,
               particles=sum(pa.get_number_of_particles(real=True) for pa in app.particles),
               fluid=int(real.sum()), steps=int(app.solver.count), t=float(app.solver.t),
               solve_s=solve, scheme=getattr(app.options, "scheme", "tvf"))
    if case == "dam_break":
        out.update(front_x=float(fluid.x[real].max()), x0_min=float(x0.min()), x0_max=float(x0.max()))
    else:
        out["y"] = fluid.y[real].tolist()
        out["u"] = fluid.u[real].tolist()
    print("RESULT " + json.dumps(out), flush=True)


def main() -> None:
    case = sys.argv.pop(1)
    if case == "dam_break":
        from pysph.examples import dam_break_2d as ex

        class DamBreak(ex.DamBreak2D):
            def create_particles(self):
                arrays = super().create_particles()
                for pa in arrays:
                    pa.h[:] = self.h
                    pa.m[:] = self.dx**2 * ex.ro
                return arrays

        run(DamBreak(fname="dam_break_2d"), case)
    elif case == "poiseuille":
        from pysph.examples import poiseuille as ex

        run(ex.PoiseuilleFlow(fname="poiseuille"), case)
    else:
        raise SystemExit(f"unknown case {case!r}: dam_break or poiseuille")


if __name__ == "__main__":
    main()
