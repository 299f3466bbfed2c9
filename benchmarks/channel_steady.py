"""The Mendes-Dutra J = 10 channel's steady error at high resolution, started from its exact profile.

    python benchmarks/channel_steady.py ACROSS [--t-end 0.1] [--every 0.02] [--from-rest]

A channel started from rest needs about 0.25 s of flow to be steady (511,275 explicit
steps at 80 across); started from the exact steady profile, only the discretisation error
has to settle, and its approach is close to exponential, so Aitken's extrapolation of the
last three samples estimates the steady value (checked at 20 and 40 across against runs
from rest: docs/benchmarks.md). Prints the L2 error and the plug's speed error at every
sample, then the extrapolation; the scene is cost_error.py's J = 10 channel (its defaults:
the kernel correction and the pair shear rate, explicit step).
"""

from __future__ import annotations

import argparse
import time

import cost_error
import numpy as np

from sphflow.analytic import channel_profile
from sphflow.fields import FLUID
from sphflow.runner import Simulation
from sphflow.validation import relative_l2


def aitken(e: list[float]) -> float:
    """Aitken's delta-squared limit of the last three of equally spaced samples."""
    a, b, c = e[-3:]
    d1, d2 = b - a, c - b
    return c if d1 == d2 else c - d2 * d2 / (d2 - d1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("across", type=int)
    ap.add_argument("--t-end", type=float, default=0.1)
    ap.add_argument("--every", type=float, default=0.02)
    ap.add_argument("--from-rest", action="store_true")
    args = ap.parse_args()
    s, _ = cost_error.channel(cost_error.MENDES_DUTRA_J10, args.t_end)(args.across, False)
    law = s.material.rheology
    width = cost_error.WIDTH

    def exact(y):
        return channel_profile(y, width, cost_error.CHANNEL_FORCE, s.material.rho0, law.model, law.law_parameters())

    sim = Simulation(s)
    st = sim.state
    if not args.from_rest:
        fluid = st.kind == FLUID
        st.vel[fluid, 0] = exact(st.pos[fluid, 1])
        sim.evaluate()
    l2s, plugs = [], []
    t0 = time.perf_counter()
    target = 0.0
    while target < args.t_end - 1e-12:
        target = min(target + args.every, args.t_end)
        status, _ = sim.advance(target, 10**12)
        if status not in (0, 1):
            raise SystemExit(f"the run stopped with status {status}")
        fluid = st.kind == FLUID
        y, u = st.pos[fluid, 1], st.vel[fluid, 0]
        ref = exact(y)
        l2s.append(relative_l2(u, ref))
        mid = np.abs(y - 0.5 * width) < width / args.across  # the two central rows
        plugs.append(float(u[mid].mean() / ref[mid].mean() - 1))
        print(f"across {args.across}  t {sim.t:.4f} s  steps {sim.steps}  L2 {100 * l2s[-1]:.5f} %  "
              f"plug {100 * plugs[-1]:+.5f} %  wall {time.perf_counter() - t0:.0f} s", flush=True)
    if len(l2s) >= 3:
        print(f"Aitken, last three: L2 {100 * aitken(l2s):.5f} %  plug {100 * aitken(plugs):+.5f} %")


if __name__ == "__main__":
    main()
