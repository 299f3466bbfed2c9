"""Service settings: defaults, ``SPHFLOW_*`` environment variables, command-line flags."""

from __future__ import annotations

import os
from pathlib import Path

from typing import Literal

from pydantic import BaseModel, Field

ENV_PREFIX = "SPHFLOW_"


class Settings(BaseModel):
    """Everything the API and its workers share; workers get it through the environment."""

    runs_dir: Path = Field(Path("runs"), description="folder of the run database and of one folder per run")
    workers: int = Field(1, ge=0, le=64, description="local worker processes started by `sphflow serve` "
                         "(concurrent runs); 0: none (workers started apart, or Dask)")
    threads_per_worker: int | None = Field(None, ge=1, description="Numba threads per worker; default cores / workers")
    dask_scheduler: str | None = Field(None, description="address of a Dask scheduler (tcp://host:port); "
                                       "when set, runs go to that cluster instead of local workers")
    dask_concurrency: int = Field(4, ge=1, description="runs in flight on the Dask cluster at once")
    token: str | None = Field(None, description="bearer token required by every state-changing request when set")
    token_reads: bool = Field(False, description="with a token: every read needs it too (all but /health and the "
                              "API docs); without this, reads are open and show no worker host:pid")
    max_particles: int = Field(250_000, ge=1, description="largest particle count a run may have")
    max_steps: int = Field(5_000_000, ge=1, description="largest numerics.max_steps a run may ask for")
    max_wall_time_s: float = Field(6 * 3600.0, gt=0, description="wall-time cap per run; a run past it fails")
    max_queued: int = Field(200, ge=1, description="queued runs accepted before submissions get 429")
    max_request_bytes: int = Field(1_000_000, ge=1024, description="largest request body accepted (413 above)")
    max_sweep_points: int = Field(200, ge=1, description="largest number of points a sweep may have")
    max_sweep_particles: int = Field(2_000_000, ge=1, description="largest sum over a sweep's points of their "
                                     "particle bounds, checked before any point is built")
    max_frames: int = Field(10_000, ge=2, description="most frames a run may write (t_end / output_interval + 2)")
    min_output_interval: float = Field(1e-6, gt=0, description="smallest output_interval a run may ask for [s]")
    max_run_bytes: int = Field(4 * 10**9, ge=1, description="largest trajectory a run may write, estimated at "
                               "admission from its frames, particles and fields [bytes]")
    disk_budget_bytes: int = Field(100 * 10**9, ge=1, description="what the runs folder may hold: files on disk "
                                   "plus the size bounds of queued and running runs [bytes]")
    disk_reserve_bytes: int = Field(10**9, ge=0, description="free space the file system keeps beyond all "
                                    "reservations; submissions are refused below it [bytes]")
    max_attempts: int = Field(3, ge=1, description="starts of a run (a stopped worker requeues it) before it fails")
    read_timeout_s: float = Field(10.0, gt=0, description="longest a read waits for a locked trajectory before 503")
    read_threads: int = Field(4, ge=1, le=64, description="threads reading run files at once (more requests wait)")
    poll_interval_s: float = Field(0.2, gt=0, description="how often an idle worker looks for queued runs")
    warmup: Literal["default", "all", "none"] = Field(
        "default", description="what a worker loads, or compiles on a cold cache, before its first run "
        "(sphflow.warmup): the default path (the 2D WCSPH dam break's), all paths (`sphflow compile`'s), or none")
    heartbeat_s: float = Field(1.0, gt=0, description="how often a busy worker records progress")
    stale_after_s: float = Field(30.0, gt=0, description="a running run whose worker is silent this long has failed")
    dask_storage: str | None = Field(None, description="where Dask tasks write trajectories: a folder both the "
                                     "cluster and the service see, or an fsspec URL (s3://bucket/prefix); "
                                     "default the runs folder itself (a cluster on this machine or a shared disk)")

    @classmethod
    def from_env(cls, **overrides) -> Settings:
        """Defaults, then ``SPHFLOW_<FIELD>`` variables, then ``overrides`` (None values ignored)."""
        values = {}
        for name in cls.model_fields:
            raw = os.environ.get(ENV_PREFIX + name.upper())
            if raw is not None and raw != "":
                values[name] = raw
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls.model_validate(values)

    def to_env(self) -> dict[str, str]:
        """The settings as ``SPHFLOW_*`` variables, for worker processes."""
        out = {}
        for name, value in self.model_dump().items():
            if value is not None:
                out[ENV_PREFIX + name.upper()] = str(value)
        return out
