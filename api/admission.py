"""Admission of runs and sweeps: building the scenario of a request, the service limits, the queue cap.

Everything here runs before a record exists; what passes is stored and queued by
``submit_run`` and ``submit_sweep``, which the POST endpoints call.
"""

import json
import math

from fastapi import HTTPException
from pydantic import ValidationError

from api.errors import LimitError, RequestInvalid, validation_detail
from api.models import SceneRequest, SweepRequest
from api.settings import Settings
from api.store import RunStore
from sphflow import run_status
from sphflow.overrides import OverrideError, from_scene
from sphflow.spec import Scenario
from sphflow.sweeps import grid_points, point_scenario


def count_particles(s: Scenario, cap: int) -> int:
    """Particles of a scenario; refuses without building when a bound already passes ``cap``."""
    from sphflow.derived import derive
    from sphflow.particles import build_particles

    bound = 0.0
    for block in [*s.fluid, *s.walls]:
        sites = 1.0
        for a in range(s.dim):
            sites *= (block.hi[a] - block.lo[a]) / s.dx + 2.0
        bound += sites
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
    try:
        s = from_scene(body.scene, dict(body.overrides))
    except ValidationError as err:
        raise LimitError(422, [], "", "") from err
    except OverrideError as err:
        raise LimitError(422, [*loc, "overrides", err.key], err.reason, "value_error") from err
    except Exception as err:  # noqa: BLE001 - a scene refusing its arguments (e.g. an overflow) is a 422
        raise LimitError(422, [*loc, "overrides"], f"{type(err).__name__}: {str(err).strip(chr(39))}",
                         "value_error") from err
    asked = any(k in ("max_steps", "numerics.max_steps") for k in body.overrides)
    return s, asked


def admit(settings: Settings, body, loc: list) -> tuple[Scenario, int]:
    """Validate a run request against the service limits; returns the scenario and its particles."""
    try:
        s, asked_steps = scenario_from_request(body, loc)
    except LimitError as err:
        cause = err.__cause__
        if isinstance(cause, ValidationError):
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
    return s, particles


def check_wall_time(settings: Settings, max_wall_time_s: float | None) -> None:
    """A run's own wall-time cap may not pass the service's."""
    if max_wall_time_s is not None and max_wall_time_s > settings.max_wall_time_s:
        raise LimitError(422, ["query", "max_wall_time_s"],
                         f"{max_wall_time_s:g} s asked; this service allows at most {settings.max_wall_time_s:g} s",
                         "limit.wall_time")


def check_queue(settings: Settings, store: RunStore, extra: int) -> None:
    """429 when ``extra`` more runs would pass the queue cap."""
    queued = store.count(run_status.QUEUED)
    if queued + extra > settings.max_queued:
        raise HTTPException(429, f"{queued} runs are queued and the limit is {settings.max_queued}; "
                            "retry when some have started", headers={"Retry-After": "10"})


def admit_sweep(settings: Settings, store: RunStore, body: SweepRequest) -> list[tuple[Scenario, int]]:
    """The scenario and particles of every grid point, or the first refusal (the queue cap before any point)."""
    count = math.prod(len(v) for v in body.grid.values())  # before building any point
    if count > settings.max_sweep_points:
        raise LimitError(422, ["body", "grid"], f"{count:,} points; this service takes at most "
                         f"{settings.max_sweep_points}", "limit.sweep_points")
    try:
        points = grid_points(body.grid)
    except ValueError as err:
        raise LimitError(422, ["body", "grid"], str(err), "value_error") from err
    check_queue(settings, store, len(points))
    admitted = []
    for index, point in enumerate(points):
        base = body.base
        if isinstance(base, SceneRequest):
            # built without re-validation: the merged overrides may outnumber a request's own
            req = SceneRequest.model_construct(scene=base.scene, overrides={**base.overrides, **point})
        else:
            try:
                req = point_scenario(base, point)
            except ValidationError as err:
                raise RequestInvalid(validation_detail(err, ["body", "grid", f"point {index}"])) from err
            except (KeyError, IndexError, ValueError, TypeError) as err:
                raise LimitError(422, ["body", "grid"], f"point {index}: {err}", "value_error") from err
        admitted.append(admit(settings, req, ["body", "grid", f"point {index}"]))
    return admitted


def submit_run(settings: Settings, store: RunStore, body, max_wall_time_s: float | None) -> dict:
    """Admit, store and queue one run; returns its record."""
    check_wall_time(settings, max_wall_time_s)
    s, particles = admit(settings, body, ["body"])
    check_queue(settings, store, 1)
    return store.create(s.model_dump_json(), name=s.name, particles=particles, t_end=s.t_end,
                        max_wall_time_s=max_wall_time_s or settings.max_wall_time_s)


def submit_sweep(settings: Settings, store: RunStore, body: SweepRequest) -> str:
    """Admit every point, then store the sweep and queue its runs; returns the sweep id."""
    admitted = admit_sweep(settings, store, body)
    base_json = json.loads(body.base.model_dump_json())
    sweep_id = store.create_sweep(base_json, body.grid, len(admitted))
    for index, (s, particles) in enumerate(admitted):
        store.create(s.model_dump_json(), name=s.name, particles=particles, t_end=s.t_end,
                     max_wall_time_s=settings.max_wall_time_s, sweep_id=sweep_id, sweep_index=index)
    return sweep_id
