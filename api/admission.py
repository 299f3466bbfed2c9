"""Admission of runs and sweeps: building the scenario of a request, the service limits, the queue cap.

Everything here runs before a record exists; what passes is stored and queued by
``submit_run`` and ``submit_sweep``, which the POST endpoints call.
"""

import json
import math
import shutil

from pydantic import ValidationError

from api.errors import LimitError, RequestInvalid, ServiceError, validation_detail
from api.models import SceneRequest, SweepRequest
from api.settings import Settings
from api.store import QueueFull, RunStore
from sphflow.fields import frame_variables
from sphflow.overrides import OverrideError, from_scene
from sphflow.spec import Scenario
from sphflow.sweeps import grid_points, point_scenario
from sphflow.trajectory import FRAME_SCALARS

# a file's own structure (header, particle ids, kind, mass, attributes) beside its frames
FILE_OVERHEAD_BYTES = 1 << 20
CHUNK_INDEX_BYTES = 64.0


def particle_bound(s: Scenario) -> float:
    """An upper bound on the particles of a scenario, from its blocks' extents alone (nothing built)."""
    bound = 0.0
    for block in [*s.fluid, *s.walls]:
        sites = 1.0
        for a in range(s.dim):
            sites *= (block.hi[a] - block.lo[a]) / s.dx + 2.0
        bound += sites
    return bound


def output_bounds(s: Scenario, particles: int) -> tuple[float, float]:
    """Upper bounds on a run's frames and on its trajectory's size [bytes].

    Frames: one per ``output_interval`` up to ``t_end``, the initial one and a last one;
    bytes per frame: 8 (4 with float32 output) per particle and per-frame variable (the positions and
    the output fields; compression not counted), 8 per scalar, and HDF5's index of the frame's chunks (measured at 40-50 bytes
    per chunk; 64 counted); then the file's own structure. A run that stops early writes less."""
    frames = math.floor(s.t_end / s.frame_interval()) + 2.0
    variables = len(frame_variables(s.dim, s.output_fields))
    value_bytes = 4.0 if s.output_precision == "float32" else 8.0
    per_frame = value_bytes * particles * variables + (8.0 + CHUNK_INDEX_BYTES) * len(FRAME_SCALARS) \
        + CHUNK_INDEX_BYTES * variables
    return frames, frames * per_frame + 16.0 * particles + FILE_OVERHEAD_BYTES


def count_particles(s: Scenario, cap: int) -> int:
    """Particles of a scenario; refuses without building when a bound already passes ``cap``."""
    from sphflow.derived import derive
    from sphflow.particles import build_particles

    bound = particle_bound(s)
    if not math.isfinite(bound) or bound > 4 * cap:
        raise LimitError(422, ["body", "dx"], f"about {bound:.3g} particles; this service takes at most {cap:,}",
                         "limit.particles")
    return build_particles(s, derive(s)).n


def scenario_from_request(body: SceneRequest | Scenario, loc: list) -> tuple[Scenario, bool]:
    """The scenario of a request, and whether the request set ``max_steps`` itself.

    A budget equal to the spec's default counts as not set (the specs of GET /scenes
    carry it), so such a run gets the service's cap instead of a refusal."""
    default = type(body.numerics).model_fields["max_steps"].default if isinstance(body, Scenario) else None
    if isinstance(body, Scenario):
        return body, body.numerics.max_steps != default
    for key, value in body.overrides.items():
        where = non_finite(value)
        if where is not None:
            raise LimitError(422, [*loc, "overrides", key, *where], f"{_number_words(value, where)} is no number: "
                             "give a finite value", "value_error")
    try:
        s = from_scene(body.scene, dict(body.overrides))
    except ValidationError as err:
        culprit = _culprit(body, err)
        if culprit is not None:
            first = err.errors()[0]["msg"]
            raise LimitError(422, [*loc, "overrides", culprit], f"with {culprit} = {body.overrides[culprit]!r} "
                             f"the {body.scene} scene cannot be built: {first}", "value_error") from err
        raise LimitError(422, [], "", "") from err
    except OverrideError as err:
        reason = _unknown_key(body.scene, err) if err.reason.startswith("not a parameter") else err.reason
        raise LimitError(422, [*loc, "overrides", err.key], reason, "value_error") from err
    except Exception as err:  # noqa: BLE001 - a scene refusing its arguments (e.g. an overflow) is a 422
        culprit = _culprit(body, err)
        raise LimitError(422, [*loc, "overrides", *([culprit] if culprit else [])],
                         f"{type(err).__name__}: {str(err).strip(chr(39))}", "value_error") from err
    asked = any(k in ("max_steps", "numerics.max_steps") for k in body.overrides)
    return s, asked


def non_finite(value, where=()) -> tuple | None:
    """Where in a JSON value a NaN or an infinity sits (() for the value itself), None if nowhere."""
    if isinstance(value, float) and not math.isfinite(value):
        return tuple(where)
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, v in items:
        found = non_finite(v, (*where, k))
        if found is not None:
            return found
    return None


def _number_words(value, where: tuple) -> str:
    """NaN, Infinity or -Infinity, as JSON text spells them."""
    for k in where:
        value = value[k]
    return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


def _culprit(body: SceneRequest, err: Exception) -> str | None:
    """The override a scene's refusal comes from, when its message names no key the request wrote:
    the one without which the scene builds (overrides are dropped one at a time)."""
    written = set(body.overrides)
    if isinstance(err, ValidationError):
        named = [".".join(str(p) for p in e["loc"]) for e in err.errors()]
        if all(n and any(n == k or n.startswith(k + ".") for k in written) for n in named):
            return None
    for key in body.overrides:
        rest = {k: v for k, v in body.overrides.items() if k != key}
        try:
            from_scene(body.scene, rest)
        except Exception:  # noqa: BLE001 - still refused: not this key alone
            continue
        return key
    return None


def _unknown_key(scene: str, err: OverrideError) -> str:
    """An unknown scene keyword's refusal: the close names, not every name."""
    import difflib

    from sphflow.overrides import scene_keywords

    close = difflib.get_close_matches(err.key, sorted(scene_keywords(scene)), n=3, cutoff=0.6)
    hint = f"did you mean {' or '.join(close)}? " if close else ""
    return (f"not a parameter of the {scene} scene; {hint}GET /scenes lists its parameters, and dotted keys "
            "(numerics.cfl) set any spec path")


def _output_loc(body, loc: list) -> list:
    """Where the request set the frame interval (or would set it)."""
    if isinstance(body, SceneRequest) and "output_interval" in body.overrides:
        return [*loc, "overrides", "output_interval"]
    return [*loc, "output_interval"]


def scenario_within_limits(settings: Settings, body, loc: list) -> Scenario:
    """The scenario of a request, checked against every service limit that needs no particles."""
    try:
        s, asked_steps = scenario_from_request(body, loc)
    except LimitError as err:
        cause = err.__cause__
        if isinstance(cause, ValidationError) and not err.loc:  # no culprit named: pydantic's own errors
            raise RequestInvalid(validation_detail(cause, [*loc, "overrides"])) from cause
        raise
    if s.numerics.max_steps > settings.max_steps:
        if asked_steps:
            raise LimitError(422, [*loc, "numerics", "max_steps"],
                             f"{s.numerics.max_steps:,} steps asked; this service allows at most "
                             f"{settings.max_steps:,}",
                             "limit.steps")
        s = s.model_copy(update={"numerics": s.numerics.model_copy(update={"max_steps": settings.max_steps})})
    for k, block in enumerate(s.fluid):
        if block.mesh is not None:
            # a path would make the service read its own disk on a client's behalf
            raise LimitError(422, [*loc, "fluid", k, "mesh"], "surface mesh files are read from the local disk: "
                             "the service does not take them; run mesh scenes with the library or `sphflow run`",
                             "value_error")
    if s.frame_interval() < settings.min_output_interval:
        raise LimitError(422, _output_loc(body, loc), f"a frame every {s.frame_interval():g} s asked; this service "
                         f"writes at most one every {settings.min_output_interval:g} s", "limit.output_interval")
    frames, _ = output_bounds(s, 0)
    if frames > settings.max_frames:
        raise LimitError(422, _output_loc(body, loc), f"t_end / output_interval = {s.t_end:g} / "
                         f"{s.frame_interval():g} s makes {frames:,.0f} frames; this service writes at most "
                         f"{settings.max_frames:,} per run", "limit.frames")
    return s


def particles_within_limits(settings: Settings, s: Scenario, body, loc: list) -> tuple[int, int]:
    """The particles of a scenario and the bound on its file's size, both within the limits."""
    try:
        particles = count_particles(s, settings.max_particles)
    except LimitError as err:
        err.loc = [*loc, *err.loc[1:]]
        raise
    except Exception as err:  # noqa: BLE001 - any failure to lay out a user's spec is the spec's fault
        raise LimitError(422, loc, f"cannot build the particles: {type(err).__name__}: {err}", "value_error") from err
    if particles > settings.max_particles:
        raise LimitError(422, [*loc, "dx"], f"{particles:,} particles; this service takes at most "
                         f"{settings.max_particles:,}", "limit.particles")
    frames, size = output_bounds(s, particles)
    if size > settings.max_run_bytes:
        raise LimitError(422, _output_loc(body, loc), f"{frames:,.0f} frames of {particles:,} particles and "
                         f"{len(frame_variables(s.dim, s.output_fields))} variables make up to {size / 1e9:,.2f} GB; "
                         f"this service writes at most {settings.max_run_bytes / 1e9:,.2f} GB per run (fewer frames, "
                         "particles or output_fields)", "limit.bytes")
    return particles, int(size)


def admit(settings: Settings, body, loc: list) -> tuple[Scenario, int, int]:
    """Validate a run request against the service limits; returns the scenario, its particles and size bound."""
    s = scenario_within_limits(settings, body, loc)
    particles, size = particles_within_limits(settings, s, body, loc)
    return s, particles, size


def check_wall_time(settings: Settings, max_wall_time_s: float | None) -> None:
    """A run's own wall-time cap may not pass the service's."""
    if max_wall_time_s is not None and max_wall_time_s > settings.max_wall_time_s:
        raise LimitError(422, ["query", "max_wall_time_s"],
                         f"{max_wall_time_s:g} s asked; this service allows at most {settings.max_wall_time_s:g} s",
                         "limit.wall_time")


def room_left(settings: Settings, store: RunStore) -> int:
    """Bytes that queued and running runs may reserve in all: the folder's budget less what is on disk,
    and no more than the file system's free space less its reserve."""
    free = shutil.disk_usage(store.runs_dir).free - settings.disk_reserve_bytes
    return int(min(settings.disk_budget_bytes - store.bytes_on_disk(), free))


def _queue(settings: Settings, store: RunStore, entries: list[dict], sweep=None) -> list[dict]:
    """Insert runs with the queue cap and the disk budget checked in the same transaction."""
    try:
        return store.create_runs(entries, sweep=sweep, max_queued=settings.max_queued,
                                 max_reserved_bytes=room_left(settings, store))
    except QueueFull as err:
        if err.kind == "queue":
            raise ServiceError(429, "limit.queue", err.reason, {"Retry-After": "10"}) from err
        raise ServiceError(429, "limit.disk", err.reason) from err


def _entry(settings: Settings, s: Scenario, particles: int, size: int, max_wall_time_s: float | None,
           sweep_index: int | None = None) -> dict:
    return dict(spec_json=s.model_dump_json(), name=s.name, particles=particles, t_end=s.t_end,
                max_wall_time_s=max_wall_time_s or settings.max_wall_time_s, sweep_index=sweep_index, est_bytes=size)


def admit_sweep(settings: Settings, body: SweepRequest) -> list[tuple[Scenario, int, int]]:
    """The scenario, particles and size bound of every grid point, or the first refusal.

    The point count, then every point's scenario and the sum of their particle bounds are
    checked before any point's particles are built (building is what takes time)."""
    for key, values in body.grid.items():
        for i, v in enumerate(values):
            if isinstance(v, float) and not math.isfinite(v):
                raise LimitError(422, ["body", "grid", key, i], f"{_number_words(v, ())} is no number: give a finite value",
                                 "value_error")
    count = math.prod(len(v) for v in body.grid.values())  # before building any point
    if count > settings.max_sweep_points:
        raise LimitError(422, ["body", "grid"], f"{count:,} points; this service takes at most "
                         f"{settings.max_sweep_points}", "limit.sweep_points")
    try:
        points = grid_points(body.grid)
    except ValueError as err:
        raise LimitError(422, ["body", "grid"], str(err), "value_error") from err
    scenarios = []
    for index, point in enumerate(points):
        base = body.base
        loc = ["body", "grid", f"point {index}"]
        if isinstance(base, SceneRequest):
            # built without re-validation: the merged overrides may outnumber a request's own
            req = SceneRequest.model_construct(scene=base.scene, overrides={**base.overrides, **point})
        else:
            try:
                req = point_scenario(base, point)
            except ValidationError as err:
                raise RequestInvalid(validation_detail(err, loc)) from err
            except (KeyError, IndexError, ValueError, TypeError) as err:
                raise LimitError(422, ["body", "grid"], f"point {index}: {err}", "value_error") from err
        scenarios.append((req, scenario_within_limits(settings, req, loc), loc))
    bound = sum(particle_bound(s) for _, s, _ in scenarios)
    if not math.isfinite(bound) or bound > settings.max_sweep_particles:
        raise LimitError(422, ["body", "grid"], f"the points have up to {bound:,.0f} particles in all; this service "
                         f"takes at most {settings.max_sweep_particles:,} per sweep", "limit.sweep_particles")
    return [(s, *particles_within_limits(settings, s, req, loc)) for req, s, loc in scenarios]


def submit_run(settings: Settings, store: RunStore, body, max_wall_time_s: float | None) -> dict:
    """Admit, store and queue one run; returns its record."""
    check_wall_time(settings, max_wall_time_s)
    s, particles, size = admit(settings, body, ["body"])
    return _queue(settings, store, [_entry(settings, s, particles, size, max_wall_time_s)])[0]


def submit_sweep(settings: Settings, store: RunStore, body: SweepRequest) -> str:
    """Admit every point, then store the sweep and queue its runs, all or none; returns the sweep id."""
    import uuid

    admitted = admit_sweep(settings, body)
    sweep_id = uuid.uuid4().hex
    entries = [_entry(settings, s, particles, size, None, index) for index, (s, particles, size) in enumerate(admitted)]
    sweep = {"base": json.loads(body.base.model_dump_json()), "grid": body.grid, "points": len(admitted)}
    _queue(settings, store, entries, sweep=(sweep_id, sweep))
    return sweep_id
