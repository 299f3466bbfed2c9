"""Pictures of a run: frames, an animation and a diagnostics summary (``sphflow render``).

    sphflow render runs/slump.nc --field yielded -o runs/slump-frames
    paths = sphflow.render.render("runs/slump.nc", "out", field="viscosity")

Frames are scatter plots of the particles (2D: x-y; 3D: a perspective view), fluid
coloured by the chosen field on one colour scale for the whole run, walls grey. The
animation is a GIF (Pillow, which matplotlib already needs) or an MP4 (needs ``ffmpeg``
on the PATH). Everything is drawn on bare matplotlib ``Figure`` objects, never pyplot's
global state, so rendering is safe in threads (the service's preview uses the same).
"""

from __future__ import annotations

import io
import shutil
import subprocess
from pathlib import Path

import numpy as np

from sphflow.fields import OUTPUT_FIELDS, fluid_mask
from sphflow.trajectory import open_run

#: field -> (label, units): the output fields, and "speed" and "yielded" derived from them
FIELDS = {
    "speed": ("speed", "m s-1"),
    **{name: (f.label, f.units) for name, f in OUTPUT_FIELDS.items() if not f.components},
    "yielded": ("yielded (stress above tau0)", "-"),
}


def field_values(ds, field: str) -> np.ndarray:
    """The field for every frame and particle, shape (time, particle) (through ``ds.sph.field``)."""
    if field not in FIELDS:
        raise ValueError(f"field {field!r}: choose one of {', '.join(FIELDS)}")
    return ds.sph.field(field).values


def colour_limits(values: np.ndarray, fluid: np.ndarray, field: str) -> tuple[float, float]:
    """One colour scale for ``values`` (time, particle) over the fluid."""
    if field == "yielded":
        return 0.0, 1.0
    v = values[:, fluid]
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(v, [1, 99])  # robust to a few outliers (a splash, a wall spike)
    return float(lo), float(hi if hi > lo else lo + 1e-12)


def draw_frame(fig, ds, k: int, values, fluid, field: str, *, limits, ax=None):
    """Draw frame ``k`` on ``fig`` (into ``ax`` if given): fluid coloured by ``values[k]`` on
    ``limits``, walls grey, a colour bar; a 2D scatter, or a 3D one for 3D runs. Returns the axes."""
    dim = 3 if "z" in ds else 2
    label, units = FIELDS.get(field, (ds[field].attrs.get("long_name", field) if field in ds else field,
                                      ds[field].attrs.get("units", "") if field in ds else ""))
    x = ds.x.values[k]
    if dim == 2:
        ax = ax or fig.add_subplot()
        y = ds.y.values[k]
        ax.scatter(x[~fluid], y[~fluid], s=3, c="0.65", linewidths=0)
        sc = ax.scatter(x[fluid], y[fluid], s=5, c=values[k, fluid], cmap="viridis", vmin=limits[0],
                        vmax=limits[1], linewidths=0)
        ax.set_aspect("equal")
        ax.set_xlim(ds.x.values.min(), ds.x.values.max())
        ax.set_ylim(ds.y.values.min(), ds.y.values.max())
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    else:
        ax = ax or fig.add_subplot(projection="3d")
        y, z = ds.y.values[k], ds.z.values[k]
        ax.scatter(x[~fluid], y[~fluid], z[~fluid], s=1, c="0.75", linewidths=0, alpha=0.3)
        sc = ax.scatter(x[fluid], y[fluid], z[fluid], s=3, c=values[k, fluid], cmap="viridis",
                        vmin=limits[0], vmax=limits[1], linewidths=0)
        for axis, name in zip("xyz", ("x", "y", "z")):
            getattr(ax, f"set_{axis}lim")(ds[name].values.min(), ds[name].values.max())
            getattr(ax, f"set_{axis}label")(f"{name} [m]")
        ax.set_box_aspect([np.ptp(ds[c].values) or 1.0 for c in ("x", "y", "z")])
    fig.colorbar(sc, ax=ax, label=f"{label} [{units}]", shrink=0.8)
    ax.set_title(f"{ds.attrs.get('title', '')}, t = {float(ds.time.values[k]):.4g} s", fontsize=9)
    return ax


def _frame_png(ds, k: int, values, fluid, limits, field: str, dpi: int) -> bytes:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), dpi=dpi)
    draw_frame(fig, ds, k, values, fluid, field, limits=limits)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def frame_png(ds, field: str, dpi: int = 100) -> bytes:
    """The last frame of ``ds`` (e.g. a one-frame selection), on that frame's own colour scale."""
    values = field_values(ds, field)
    fluid = fluid_mask(ds)
    return _frame_png(ds, ds.sizes["time"] - 1, values, fluid, colour_limits(values, fluid, field), field, dpi)


def diagnostics_png(ds, dpi: int = 100) -> bytes:
    """:func:`diagnostics_figure` as a PNG."""
    buf = io.BytesIO()
    diagnostics_figure(ds, dpi).savefig(buf, format="png")
    return buf.getvalue()


def diagnostics_figure(ds, dpi: int = 100):
    """Kinetic energy, largest speed and the time step against time (a matplotlib Figure).

    The time-step panel draws, over each frame interval, the mean step (solid) and the
    smallest step the limits set (dotted), each coloured by its limit: the steps the run
    took, not the one shortened to land on the frame time (``dt``, which can be 1e-6 s).
    Trajectories written before ``dt_min`` existed show ``dt`` per frame instead.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from sphflow.engine.status import LIMIT_NAMES

    fig = Figure(figsize=(6.4, 6.0), dpi=dpi, layout="constrained")  # no clipped axis labels
    axes = fig.subplots(3, 1, sharex=True)
    t = ds.time.values
    axes[0].plot(t, ds.kinetic_energy.values)
    axes[0].set_ylabel(f"kinetic energy [{ds.kinetic_energy.attrs.get('units', '')}]")
    axes[1].plot(t, ds.max_speed.values)
    axes[1].set_ylabel("largest speed [m/s]")
    ax = axes[2]
    colours = {code: f"C{code}" for code in range(len(LIMIT_NAMES))}
    if "dt_min" in ds:
        start = np.concatenate([[t[0]], t[:-1]])
        handles = []
        for code, name in enumerate(LIMIT_NAMES):
            mean = ds.dt_limit.values == code
            least = ds.dt_min_limit.values == code
            if mean.any():
                ax.hlines(ds.dt_mean.values[mean], start[mean], t[mean], colors=colours[code], lw=2)
            if least.any():
                ax.hlines(ds.dt_min.values[least], start[least], t[least], colors=colours[code], lw=1.2,
                          linestyles="dotted")
            if mean.any() or least.any():
                handles.append(Line2D([], [], color=colours[code], lw=2, label=f"{name} limit"))
        handles += [Line2D([], [], color="0.3", lw=2, label="mean step per frame"),
                    Line2D([], [], color="0.3", lw=1.2, ls="dotted", label="smallest step per frame")]
        ax.set_yscale("log")
        ax.legend(handles=handles, fontsize=7)
    else:
        limit = ds.dt_limit.values if "dt_limit" in ds else np.full(t.size, -1)
        for code, name in enumerate(LIMIT_NAMES):
            sel = limit == code
            if sel.any():
                ax.semilogy(t[sel], ds.dt.values[sel], "o", ms=3, color=colours[code], label=f"{name} limit")
        ax.legend(fontsize=7)
    ax.set_ylabel("time step [s]")
    ax.set_xlabel("t [s]")
    fig.suptitle(f"{ds.attrs.get('title', '')}: {ds.attrs.get('status', '')}, {ds.attrs.get('steps', '?')} steps",
                 fontsize=9)
    return fig


def render(path: str | Path, out_dir: str | Path, *, field: str = "speed", every: int = 1, fps: float = 10.0,
           fmt: str = "gif", dpi: int = 100) -> dict[str, Path | list[Path]]:
    """Write ``frame_NNNN.png`` (every ``every``-th frame), ``animation.gif|mp4`` and ``diagnostics.png``."""
    if fmt not in ("gif", "mp4"):
        raise ValueError(f"format {fmt!r}: choose gif or mp4")
    if every < 1:
        raise ValueError("every: at least 1")
    if fmt == "mp4" and shutil.which("ffmpeg") is None:
        raise RuntimeError("format mp4 needs ffmpeg on the PATH; use --format gif")
    ds = open_run(path)
    values = field_values(ds, field)
    fluid = fluid_mask(ds)
    limits = colour_limits(values, fluid, field)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frames = []
    for n, k in enumerate(range(0, ds.sizes["time"], every)):
        p = out / f"frame_{n:04d}.png"
        p.write_bytes(_frame_png(ds, k, values, fluid, limits, field, dpi))
        frames.append(p)
    animation = out / f"animation.{fmt}"
    if fmt == "gif":
        from PIL import Image

        images = [Image.open(p).convert("P", palette=Image.Palette.ADAPTIVE) for p in frames]
        images[0].save(animation, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        subprocess.run(["ffmpeg", "-y", "-loglevel", "error", "-framerate", str(fps), "-i",
                        str(out / "frame_%04d.png"), "-pix_fmt", "yuv420p", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
                        str(animation)], check=True)
    summary = out / "diagnostics.png"
    summary.write_bytes(diagnostics_png(ds, dpi))
    return {"frames": frames, "animation": animation, "diagnostics": summary}
