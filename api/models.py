"""Request and response bodies of the service (each field described for the OpenAPI page)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, JsonValue, StringConstraints, Tag

from sphflow import run_status
from sphflow import scenes as scene_module
from sphflow.spec import Scenario

SceneName = Literal[tuple(scene_module.SCENES)]  # type: ignore[valid-type]
RunStatus = Literal[run_status.ALL]  # type: ignore[valid-type]


class SceneRequest(BaseModel):
    """A built-in scene with overrides: plain keys are the scene's keywords, dotted keys spec paths."""

    model_config = ConfigDict(extra="forbid")
    scene: SceneName = Field(description="Name of a built-in scene (GET /scenes lists them).")
    overrides: dict[str, JsonValue] = Field(
        default_factory=dict, max_length=200,
        description="Scene keywords (e.g. {\"dx\": 0.004}) or dotted spec paths (e.g. {\"numerics.cfl\": 0.05}).",
        examples=[{"dx": 0.004, "t_end": 0.2}],
    )


def _which(value: Any) -> str:
    return "scene" if isinstance(value, dict) and "scene" in value else "scenario"


RunRequest = Annotated[
    Annotated[SceneRequest, Tag("scene")] | Annotated[Scenario, Tag("scenario")],
    Discriminator(_which),
]


class RunProgress(BaseModel):
    fraction: float = Field(description="Simulated time reached over t_end, 0 to 1.")
    sim_time_s: float = Field(description="Simulated time reached [s].")
    t_end_s: float = Field(description="Simulated end time of the run [s].")
    steps: int = Field(description="Time steps taken so far.")
    frames: int = Field(description="Frames in the trajectory file so far (readable; written in batches, up to about a second behind the computation).")
    wall_time_s: float = Field(description="Wall time the run has taken so far [s].")
    seconds_left: float | None = Field(description="Estimated wall time to the end [s]; null when unknown or "
                                       "finished.")
    compiling_s: float | None = Field(None, description="Before the first steps of a run whose worker compiles its "
                                      "path (the first such run on a cold cache): the expected compile time [s], "
                                      "from the last measurement (0: none recorded); null otherwise, and while the "
                                      "worker loads the cached code.")


class Run(BaseModel):
    id: str = Field(description="Run id: 32 hexadecimal digits.")
    status: RunStatus = Field(description="queued, running, succeeded, failed or cancelled.")
    name: str = Field(description="The scenario's name.")
    particles: int = Field(description="Particles of the run (fluid and wall).")
    progress: RunProgress = Field(description="How far the run has got.")
    failure_reason: str = Field(description="Why the run failed or was cancelled; empty otherwise.")
    cancel_requested: bool = Field(description="A cancel was asked for while it runs.")
    created: float = Field(description="Submission time, seconds since the Unix epoch.")
    started: float | None = Field(description="Start time (epoch seconds); null while queued.")
    finished: float | None = Field(description="End time (epoch seconds); null until it ends.")
    worker: str | None = Field(description="The worker running or having run it (its kind alone, e.g. 'local', "
                               "to a caller without the token when one is set).")
    max_wall_time_s: float = Field(description="Wall-time cap of this run [s].")
    sweep_id: str | None = Field(description="The sweep the run belongs to, if any.")
    links: dict[str, str] = Field(description="URLs of the run's results.")
    spec: dict | None = Field(None, description="The full scenario spec (in GET /runs/{id}).")
    file_problem: str = Field("", description="What a read found wrong with the run's trajectory file (a stable "
                              "code, then the reason); empty when nothing was.")

    @classmethod
    def from_record(cls, r: dict, with_spec: bool = False, show_worker: bool = True) -> Run:
        import json

        worker = r["worker"] if show_worker or r["worker"] is None else r["worker"].partition(":")[0]
        base = f"/runs/{r['id']}"
        return cls(
            id=r["id"], status=r["status"], name=r["name"], particles=r["particles"],
            progress=RunProgress(
                fraction=min(1.0, r["sim_time"] / r["t_end"]) if r["status"] != run_status.SUCCEEDED else 1.0,
                sim_time_s=r["sim_time"], t_end_s=r["t_end"], steps=r["steps"], frames=r["frames"],
                wall_time_s=r["wall_time"], seconds_left=r["eta_s"],
                compiling_s=r.get("compile_s") if r["status"] == run_status.RUNNING and r["steps"] == 0 else None,
            ),
            failure_reason=r["failure_reason"], cancel_requested=bool(r["cancel_requested"]),
            created=r["created"], started=r["started"], finished=r["finished"], worker=worker,
            max_wall_time_s=r["max_wall_time_s"], sweep_id=r["sweep_id"],
            links={"self": base, "trajectory": f"{base}/trajectory.nc", "frames": f"{base}/frames/{{k}}",
                   "diagnostics": f"{base}/diagnostics", "preview": f"{base}/preview.png", "cancel": f"{base}/cancel"},
            spec=json.loads(r["spec"]) if with_spec else None, file_problem=r.get("file_problem", ""),
        )


class RunList(BaseModel):
    runs: list[Run] = Field(description="The runs of this page, newest first.")
    total: int = Field(description="Runs matching the filter.")
    limit: int = Field(description="Page size asked for.")
    offset: int = Field(description="Runs skipped before this page.")


class Frame(BaseModel):
    index: int = Field(description="Frame index (0 is the initial state).")
    time: float = Field(description="Simulated time of the frame [s].")
    step: int = Field(description="Time steps taken at the frame.")
    particles: int = Field(description="Number of particles.")
    variables: dict[str, list[float]] = Field(description="Per-particle values, in particle-id order.")
    units: dict[str, str] = Field(description="Units of each variable.")


class Diagnostics(BaseModel):
    start: int = Field(0, description="Index of the first frame in these lists (the since asked for).")
    frames: int = Field(0, description="Frames in the file now.")
    dim: int = Field(2, description="Spatial dimension of the run.")
    variables: list[str] = Field(default_factory=list, description="Per-particle variables the file holds.")
    time: list[float] = Field(description="Frame times [s].")
    step: list[int] = Field(description="Steps taken at each frame.")
    dt: list[float] = Field(description="Last time step before each frame [s].")
    dt_limit: list[str] = Field(description="Time-step limit that governed most steps since the previous frame.")
    dt_min_limit: list[str] = Field(default_factory=list, description="Limit that set dt_min.")
    kinetic_energy: list[float] = Field(description="Kinetic energy of the fluid [J, J/m in 2D].")
    max_speed: list[float] = Field(description="Largest fluid speed [m/s].")
    dt_min: list[float] | None = Field(None, description="Smallest time step the limits set since the previous frame [s].")
    dt_mean: list[float] | None = Field(None, description="Mean time step since the previous frame [s].")
    viscous_iterations: list[float] | None = Field(None, description="CG iterations per implicit viscous step.")
    viscous_residual: list[float] | None = Field(None, description="Largest implicit viscous residual (relative).")
    pressure_iterations: list[float] | None = Field(None, description="Iterations per incompressible pressure solve.")
    density_error: list[float] | None = Field(None, description="Largest average density error of the pressure solves.")
    steps_limited_by: dict[str, int] = Field(description="Steps each limit governed over the whole run so far.")


GridKey = Annotated[str, StringConstraints(pattern=r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*$", max_length=200)]
GridValue = bool | int | float | str


class SweepRequest(BaseModel):
    """A base scenario (or scene) and a grid of overrides; one run per grid point."""

    model_config = ConfigDict(extra="forbid")
    base: RunRequest = Field(description="A full Scenario or {scene, overrides}.")
    grid: dict[GridKey, Annotated[list[GridValue], Field(min_length=1, max_length=1000)]] = Field(
        min_length=1, max_length=8,
        description="Override key -> list of values; the runs cover every combination.",
        examples=[{"dx": [0.004, 0.002], "numerics.cfl": [0.1, 0.05]}],
    )


class Sweep(BaseModel):
    id: str = Field(description="Sweep id.")
    points: int = Field(description="Number of runs (grid points).")
    grid: dict[str, list[GridValue]] = Field(description="The swept parameters and their values.")
    status_counts: dict[str, int] = Field(description="Runs per status.")
    runs: list[str] = Field(description="Run ids in grid order (first key varying slowest).")
    summary: str = Field(description="URL of the combined summary as NetCDF (swept parameters as dimensions).")

    @classmethod
    def from_record(cls, sw: dict) -> Sweep:
        counts: dict[str, int] = {}
        for r in sw["runs"]:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        return cls(id=sw["id"], points=sw["points"], grid=sw["grid"], status_counts=counts,
                   runs=[r["id"] for r in sw["runs"]], summary=f"/sweeps/{sw['id']}/summary.nc")


class SweepPoint(BaseModel):
    index: int = Field(description="Point index in grid order.")
    values: dict[str, GridValue] = Field(description="The swept parameters' values at this point.")
    run: str = Field(description="The point's run id.")
    status: RunStatus = Field(description="The run's status.")
    metrics: dict[str, float | None] = Field(description="Summary metrics of the run; null where not known yet.")


class SweepMetrics(BaseModel):
    id: str = Field(description="Sweep id.")
    grid: dict[str, list[GridValue]] = Field(description="The swept parameters and their values.")
    metrics: dict[str, str] = Field(description="Metric name -> its meaning and unit.")
    points: list[SweepPoint] = Field(description="One entry per grid point.")


class WorkerState(BaseModel):
    state: Literal["warming", "ready"] = Field(description="warming: loading, or on a cold cache compiling, the "
                                               "engine before its first run; ready: taking runs.")
    compiling_s: float | None = Field(description="While warming on a cold cache: the expected compile time [s], "
                                      "from the last measurement; null while it loads cached code, and when ready.")
    since: float = Field(description="When the worker entered this state (epoch seconds).")


class Health(BaseModel):
    status: Literal["ok"] = Field(description="ok when the service answers.")
    version: str = Field(description="sphflow version.")
    backend: str = Field(description="local workers or the Dask scheduler address.")
    queued: int = Field(description="Runs waiting.")
    running: int = Field(description="Runs in progress.")
    restarts: int = Field(0, description="Times the supervisor of `sphflow serve` restarted the API process.")
    warm: bool = Field(True, description="Every worker has warmed up (its compiled code loaded, or compiled; "
                       "`sphflow serve --warmup`): false while one warms up or the service's local workers "
                       "have not all started yet; true with no local workers.")
    warmup: str = Field("", description="What the workers are doing before their first run, in words: "
                        "'warming up (compiling, about N s)' on a cold cache, 'warming up (loading the compiled "
                        "code)', 'starting'; empty when warm.")
    workers: list[WorkerState] = Field(default_factory=list, description="The workers' states, oldest first.")
