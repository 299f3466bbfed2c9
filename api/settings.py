"""Service settings: defaults, ``SPHFLOW_*`` environment variables, command-line flags."""

from __future__ import annotations

import os
from pathlib import Path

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
    max_particles: int = Field(250_000, ge=1, description="largest particle count a run may have")
    max_steps: int = Field(5_000_000, ge=1, description="largest numerics.max_steps a run may ask for")
    max_wall_time_s: float = Field(6 * 3600.0, gt=0, description="wall-time cap per run; a run past it fails")
    max_queued: int = Field(200, ge=1, description="queued runs accepted before submissions get 429")
    max_request_bytes: int = Field(1_000_000, ge=1024, description="largest request body accepted (413 above)")
    max_sweep_points: int = Field(200, ge=1, description="largest number of points a sweep may have")
    poll_interval_s: float = Field(0.2, gt=0, description="how often an idle worker looks for queued runs")
    heartbeat_s: float = Field(1.0, gt=0, description="how often a busy worker records progress")
    stale_after_s: float = Field(30.0, gt=0, description="a running run whose worker is silent this long has failed")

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
