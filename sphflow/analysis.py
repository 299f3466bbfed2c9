"""Measures of the application scenes, read from a trajectory (an :class:`xarray.Dataset`)
through its ``ds.sph`` accessor (:mod:`sphflow.accessor`).

* :func:`debris_front`: run-out distance and front speed of a debris flow over time.
* :func:`melt_progress`: how much of a melting object is above its solidus and liquidus,
  and how far it has spread and sunk.
"""

from __future__ import annotations

import numpy as np
import xarray as xr



def debris_front(ds: xr.Dataset) -> xr.Dataset:
    """Front position, run-out and front speed per frame of a :func:`~sphflow.scenes.debris_flow` run.

    The front is the largest x of the fluid (the flow runs towards +x; ``front_x`` is
    negative while the front is still on the slope). The run-out is the distance the
    front has travelled past the toe of the slope, which the scene puts at ``x = 0``
    (0 until it gets there). The front speed is the
    centred difference of the front position between frames (one-sided at the ends).
    """
    front = ds.sph.front("x").values
    t = ds.time.values
    speed = np.gradient(front, t) if len(t) > 1 else np.zeros_like(front)
    return xr.Dataset(
        {
            "front_x": ("time", front, {"long_name": "largest x of the fluid", "units": "m"}),
            "runout": ("time", np.maximum(front, 0.0),
                       {"long_name": "run-out distance of the front past the toe of the slope (x = 0)", "units": "m"}),
            "front_speed": ("time", speed, {"long_name": "speed of the front along x", "units": "m s-1"}),
        },
        coords={"time": ds.time},
        attrs={"final_runout_m": float(max(front[-1], 0.0)), "largest_front_speed_m_s": float(speed.max())},
    )


def melt_progress(ds: xr.Dataset) -> xr.Dataset:
    """Melted fractions, height and spread per frame of a run with a ``jump_ramp`` material.

    ``above_solidus`` and ``above_liquidus`` are the fractions of the fluid particles
    (equal masses, so of the mass) above ``T_solid`` and ``T_liquid``; ``height`` is the
    top of the fluid along the vertical axis and ``spread`` its largest horizontal
    distance from its initial centre.
    """
    s = ds.sph.scenario
    if s.material.thermal is None or s.material.thermal.model != "jump_ramp" or "temperature" not in ds:
        raise ValueError("melt_progress needs a run with the heat model and a jump_ramp material")
    fluid = ds.sph.fluid.values
    temp = ds.temperature.values[:, fluid]
    plan = [ds[a].values[:, fluid] for a in "xyz"[: s.dim - 1]]
    centre = [p[0].mean() for p in plan]
    radius = np.sqrt(sum((p - c) ** 2 for p, c in zip(plan, centre)))
    th = s.material.thermal
    return xr.Dataset(
        {
            "above_solidus": ("time", (temp > th.T_solid).mean(axis=1), {"long_name": "fraction above T_solid", "units": "1"}),
            "above_liquidus": ("time", (temp > th.T_liquid).mean(axis=1), {"long_name": "fraction above T_liquid", "units": "1"}),
            "height": ("time", ds.sph.height().values, {"long_name": "top of the fluid", "units": "m"}),
            "spread": ("time", radius.max(axis=1), {"long_name": "largest horizontal distance from the initial centre", "units": "m"}),
            "mean_temperature": ("time", temp.mean(axis=1), {"long_name": "mean fluid temperature", "units": "K"}),
        },
        coords={"time": ds.time},
    )
