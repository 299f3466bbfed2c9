"""``ds.sph``: a trajectory's analysis as an xarray accessor, registered on ``import sphflow``.

    ds = sphflow.open_run("runs/dam.nc")
    ds.sph.fluid                     # particle mask from the ``kind`` flag meanings
    ds.sph.select("wall")            # the wall particles only
    ds.sph.frame(-1)                 # the last frame as a pandas DataFrame, one row per particle
    ds.sph.energy()                  # kinetic, potential and mechanical energy per frame
    ds.sph.front(), ds.sph.height()  # surge front and column height per frame
    ds.sph.yielded()                 # where the stress is above the run's yield stress
    ds.sph.to_grid("vx", x=np.linspace(0, 0.2, 41), y=np.linspace(0, 0.1, 21))
    ds.sph.along("pressure", (0.01, 0), (0.01, 0.1))
    ds.sph.plot("speed")

Everything reads the run's own spec (the ``scenario`` attribute): kernel and support
radius for the interpolation, gravity for the potential energy, the law for the yield
stress. Positions are particle centres throughout; add half a spacing where a reference
measures the edge of the fluid.
"""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd
import xarray as xr

from sphflow.derived import derive
from sphflow.fields import KIND_MEANINGS, kind_mask
from sphflow.engine.interpolation import shepard
from sphflow.spec import Scenario

AXES = ("x", "y", "z")
VELOCITY = ("vx", "vy", "vz")
#: fields derived from the written ones, besides every per-frame variable of the file
DERIVED_FIELDS = ("speed", "yielded")


def yield_stress(scenario: Scenario) -> float:
    """The yield stress of the run's law [Pa]; ValueError for a law without one."""
    law = scenario.material.rheology
    tau0 = law.yield_stress()
    if tau0 is None:
        raise ValueError(f"field 'yielded' needs a yield-stress law; this run's rheology is {law.model!r}")
    return tau0


@xr.register_dataset_accessor("sph")
class SPHAccessor:
    """Selections, measures, interpolation and plots of a sphflow trajectory."""

    def __init__(self, ds: xr.Dataset):
        self._ds = ds

    # ------------------------------------------------------------ the run

    @functools.cached_property
    def scenario(self) -> Scenario:
        """The run's spec, from the ``scenario`` attribute."""
        text = self._ds.attrs.get("scenario")
        if not text:
            raise ValueError("this Dataset has no 'scenario' attribute: not a sphflow trajectory "
                             "(open it with sphflow.open_run)")
        return Scenario.model_validate_json(text)

    @property
    def dim(self) -> int:
        return 3 if "z" in self._ds else 2

    @property
    def axes(self) -> tuple[str, ...]:
        return AXES[: self.dim]

    @property
    def up(self) -> str:
        """The position variable along which gravity points down (y in 2D, z in 3D for the scenes)."""
        g = np.asarray(self.scenario.body_force(), dtype=float)
        return self.axes[int(np.argmax(np.abs(g)))] if np.any(g) else self.axes[-1]

    # ------------------------------------------------------------ selections

    def mask(self, kind: str) -> xr.DataArray:
        """Boolean mask over the particles of one kind (``"fluid"`` or ``"wall"``), by the flag meanings."""
        return xr.DataArray(kind_mask(self._ds, kind), dims="particle", coords={"particle": self._ds.particle})

    @property
    def fluid(self) -> xr.DataArray:
        return self.mask("fluid")

    @property
    def wall(self) -> xr.DataArray:
        return self.mask("wall")

    def select(self, kind: str) -> xr.Dataset:
        """The trajectory restricted to the particles of one kind."""
        return self._ds.isel(particle=np.flatnonzero(self.mask(kind).values))

    def _index(self, frame: int | None, time: float | None) -> int:
        """A frame index from ``frame`` (an index, negative from the end) or ``time`` (the nearest frame)."""
        n = self._ds.sizes["time"]
        if time is not None:
            return int(np.argmin(np.abs(self._ds.time.values - float(time))))
        k = -1 if frame is None else int(frame)
        if not -n <= k < n:
            raise IndexError(f"frame {frame}: this trajectory has {n} frames")
        return k % n

    # ------------------------------------------------------------ fields

    def field(self, name: str) -> xr.DataArray:
        """A per-frame field over (time, particle): any per-particle variable of the file, or
        ``speed`` (|v|) or ``yielded`` (1 where the stress intensity is above tau0, else 0)."""
        ds = self._ds
        if name == "speed":
            comps = [c for c in VELOCITY if c in ds]
            if not comps:
                raise ValueError("field 'speed' needs the velocity in the trajectory (output_fields)")
            out = np.sqrt(sum(ds[c] ** 2 for c in comps))
            return out.assign_attrs(long_name="speed", units="m s-1")
        if name == "yielded":
            return self.yielded().astype(float).assign_attrs(long_name="yielded (stress above tau0)", units="1")
        if name not in ds or ds[name].dims != ("time", "particle"):
            have = [v for v in ds.data_vars if ds[v].dims == ("time", "particle")]
            raise ValueError(f"field {name!r} is not in this trajectory (it has "
                             f"{', '.join(have + [d for d in DERIVED_FIELDS if d != 'yielded' or 'stress_intensity' in ds])})")
        return ds[name]

    def yielded(self) -> xr.DataArray:
        """Fluid particles whose stress intensity ``eta |D|`` exceeds the law's yield stress tau0,
        over (time, particle); walls are False."""
        if "stress_intensity" not in self._ds:
            raise ValueError("field 'yielded' needs stress_intensity in the trajectory (output_fields)")
        tau0 = yield_stress(self.scenario)
        out = (self._ds.stress_intensity > tau0) & self.fluid
        return out.assign_attrs(long_name=f"stress intensity above tau0 = {tau0:g} Pa")

    def yielded_fraction(self) -> xr.DataArray:
        """Fraction of the fluid particles (equal masses in the scenes: of the mass) that is yielded, per frame."""
        return self.yielded().sum("particle") / int(self.fluid.sum())

    def frame(self, frame: int | None = -1, *, time: float | None = None) -> pd.DataFrame:
        """One frame as a table: a row per particle (indexed by its id), the positions, every
        per-particle field of the file, ``speed``, ``kind`` (its meaning) and ``mass``."""
        ds = self._ds
        k = self._index(frame, time)
        one = ds.isel(time=k)
        cols = {name: one[name].values for name in ds.data_vars if ds[name].dims == ("time", "particle")}
        if any(c in ds for c in VELOCITY):
            cols["speed"] = self.field("speed").values[k]
        meanings = str(ds.kind.attrs.get("flag_meanings", "")).split() or [KIND_MEANINGS[v] for v in sorted(KIND_MEANINGS)]
        values = list(ds.kind.attrs.get("flag_values", sorted(KIND_MEANINGS)))
        names = dict(zip((int(v) for v in values), meanings))
        cols["kind"] = pd.Categorical([names.get(int(v), str(v)) for v in ds.kind.values], categories=meanings)
        cols["mass"] = ds.mass.values
        table = pd.DataFrame(cols, index=pd.Index(ds.particle.values, name="particle"))
        table.attrs["time"] = float(ds.time.values[k])
        return table

    # ------------------------------------------------------------ measures

    def energy(self) -> xr.Dataset:
        """Kinetic, potential and mechanical energy of the fluid per frame [J; J m-1 in 2D]::

            E_k = sum_j m_j |v_j|^2 / 2,    E_p = -sum_j m_j g . x_j   (zero at the origin: the floor of the scenes)

        over the fluid particles, ``g`` the run's body force per unit mass.
        """
        ds, f = self._ds, self.fluid.values
        m = ds.mass.values[f]
        if not any(c in ds for c in VELOCITY):
            raise ValueError("energy needs the velocity in the trajectory (output_fields)")
        speed2 = sum(ds[c].values[:, f] ** 2 for c in VELOCITY if c in ds)
        kinetic = 0.5 * (speed2 * m).sum(axis=1)
        g = np.asarray(self.scenario.body_force(), dtype=float)
        potential = -sum(g[a] * (ds[c].values[:, f] * m).sum(axis=1) for a, c in enumerate(self.axes))
        units = "J" if self.dim == 3 else "J m-1"
        return xr.Dataset(
            {
                "kinetic": ("time", kinetic, {"long_name": "kinetic energy of the fluid", "units": units}),
                "potential": ("time", potential, {"long_name": "potential energy of the fluid, zero at the origin",
                                                  "units": units}),
                "mechanical": ("time", kinetic + potential, {"long_name": "kinetic + potential energy",
                                                             "units": units}),
            },
            coords={"time": ds.time},
        )

    def front(self, axis: str = "x") -> xr.DataArray:
        """The largest coordinate of the fluid along ``axis`` per frame [m] (particle centres)."""
        self._check_axis(axis)
        return self._ds[axis].where(self.fluid).max("particle").assign_attrs(
            long_name=f"largest {axis} of the fluid", units="m")

    def height(self, within: tuple[float, float] | None = None) -> xr.DataArray:
        """The top of the fluid along the vertical per frame [m] (the highest particle centre);
        ``within = (lo, hi)`` keeps the particles with ``lo <= x < hi`` (e.g. the column at the
        back wall of a dam break)."""
        ds = self._ds
        keep = self.fluid
        if within is not None:
            lo, hi = within
            if not lo < hi:
                raise ValueError(f"within: (lo, hi) with lo < hi, got {within}")
            keep = keep & (ds.x >= lo) & (ds.x < hi)
        top = ds[self.up].where(keep).max("particle")
        return top.assign_attrs(long_name=f"top of the fluid along {self.up}", units="m")

    # ------------------------------------------------------------ interpolation

    def interpolate(self, field: str, points, frame: int | None = -1, *, time: float | None = None,
                    kind: str = "fluid") -> np.ndarray:
        """The field at ``points`` (p, d) by Shepard-normalised SPH interpolation over the
        particles of ``kind`` (:func:`sphflow.engine.interpolation.shepard`, the run's kernel and
        support radius; volumes ``m / rho`` with the written density, else ``rho0``; the
        periodic images across a periodic axis included). NaN where no particle is within reach."""
        ds = self._ds
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != self.dim:
            raise ValueError(f"points: an array of shape (p, {self.dim}), got {points.shape}")
        k = self._index(frame, time)
        sel = self.mask(kind).values
        values = self.field(field).values[k, sel]
        pos = np.stack([ds[c].values[k, sel] for c in self.axes], axis=1)
        rho = ds.density.values[k, sel] if "density" in ds else self.scenario.material.rho0
        volumes = np.broadcast_to(ds.mass.values[sel] / rho, values.shape)
        s = self.scenario
        h = derive(s).h
        # periodic axes: the images of the particles within h of either end take part too
        for a, periodic in enumerate(s.periodic_axes()):
            if not periodic:
                continue
            lo, hi = s.domain.lo[a], s.domain.hi[a]
            near_lo, near_hi = pos[:, a] < lo + h, pos[:, a] >= hi - h
            images = [pos[near_lo].copy(), pos[near_hi].copy()]
            images[0][:, a] += hi - lo
            images[1][:, a] -= hi - lo
            pos = np.concatenate([pos, *images])
            values = np.concatenate([values, values[near_lo], values[near_hi]])
            volumes = np.concatenate([volumes, volumes[near_lo], volumes[near_hi]])
        return shepard(points, pos, values, volumes, h, s.numerics.kernel)

    def to_grid(self, field: str, *, x, y, z=None, frame: int | None = -1, time: float | None = None,
                kind: str = "fluid") -> xr.DataArray:
        """The field interpolated onto the grid of the coordinates ``x``, ``y`` (and ``z`` in 3D),
        dims ``(y, x)`` or ``(z, y, x)`` (x fastest, so ``.plot()`` draws x across)."""
        given = {"x": x, "y": y, "z": z}
        axes = self.axes
        if (z is not None) != (self.dim == 3):
            raise ValueError(f"z: {'needed for a 3D run' if self.dim == 3 else 'this is a 2D run'}")
        coords = {a: np.atleast_1d(np.asarray(given[a], dtype=float)) for a in axes}
        for a, c in coords.items():
            if c.ndim != 1 or c.size == 0:
                raise ValueError(f"{a}: a 1-D array of coordinates")
        mesh = np.meshgrid(*(coords[a] for a in reversed(axes)), indexing="ij")  # (z,) y, x
        points = np.stack([m.ravel() for m in reversed(mesh)], axis=1)
        values = self.interpolate(field, points, frame, time=time, kind=kind).reshape(mesh[0].shape)
        k = self._index(frame, time)
        return xr.DataArray(values, dims=tuple(reversed(axes)), coords={a: coords[a] for a in axes},
                            name=field, attrs={**self.field(field).attrs, "time": float(self._ds.time.values[k])})

    def along(self, field: str, start, end, n: int = 101, frame: int | None = -1, *, time: float | None = None,
              kind: str = "fluid") -> xr.DataArray:
        """The field interpolated at ``n`` points evenly spaced from ``start`` to ``end``, over the
        distance from ``start`` [m] (coordinates x, y (z) along the line)."""
        start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        if start.shape != (self.dim,) or end.shape != (self.dim,):
            raise ValueError(f"start, end: {self.dim} coordinates each, got {start.shape} and {end.shape}")
        if n < 2:
            raise ValueError(f"n: at least 2 points, got {n}")
        s = np.linspace(0.0, 1.0, n)
        points = start + s[:, None] * (end - start)
        values = self.interpolate(field, points, frame, time=time, kind=kind)
        k = self._index(frame, time)
        distance = s * float(np.linalg.norm(end - start))
        return xr.DataArray(values, dims="distance",
                            coords={"distance": distance, **{a: ("distance", points[:, i]) for i, a in enumerate(self.axes)}},
                            name=field, attrs={**self.field(field).attrs, "time": float(self._ds.time.values[k])})

    # ------------------------------------------------------------ plot

    def plot(self, field: str = "speed", frame: int | None = -1, *, time: float | None = None, ax=None):
        """A frame's particles coloured by ``field`` (walls grey): a 2D scatter, or a 3D one
        for 3D runs, on the frame's own colour scale. Draws into ``ax`` (a 3D axes for 3D
        runs) or a new pyplot figure; returns the axes."""
        from sphflow.render import colour_limits, draw_frame

        k = self._index(frame, time)
        if ax is None:
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=(6.4, 4.2))
        else:
            fig = ax.figure
        values = self.field(field).values
        one = values[k : k + 1]
        return draw_frame(fig, self._ds, k, values, self.fluid.values, field, ax=ax,
                          limits=colour_limits(one, self.fluid.values, field))

    def _check_axis(self, axis: str) -> None:
        if axis not in self.axes:
            raise ValueError(f"axis {axis!r}: choose one of {', '.join(self.axes)}")

