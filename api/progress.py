"""The progress record of a running run, shared by the local worker and the Dask task.

A progress callback of the engine gets a :class:`sphflow.Progress` after every chunk of
steps; :class:`ProgressPace` turns that into a record for the run store about once per
heartbeat, and enforces the run's wall-time cap on every call.
"""

from __future__ import annotations

import math
import time


class ProgressPace:
    """Wall time since the start, the wall-time cap, the pace of records and the estimated time left."""

    def __init__(self, max_wall_time_s: float, every_s: float):
        self.max_wall_time_s, self.every_s = max_wall_time_s, every_s
        self.t0 = time.monotonic()
        self.last = 0.0
        self.first = None  # (wall, sim time) at the first record: the time left leaves compilation out

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def record(self, p) -> dict | None:
        """The record due after progress ``p`` (keywords of ``RunStore.progress``), None between records.

        Raises TimeoutError once the run is past its wall-time cap."""
        wall = self.elapsed()
        if wall > self.max_wall_time_s:
            raise TimeoutError(f"wall-time cap of {self.max_wall_time_s:g} s for this run reached "
                               f"at t = {p.time:.4g} s")
        if time.monotonic() - self.last < self.every_s:
            return None
        self.last = time.monotonic()
        if self.first is None:
            self.first = (wall, p.time)
        rate = (p.time - self.first[1]) / (wall - self.first[0]) if wall > self.first[0] else 0.0
        left = (p.t_end - p.time) / rate if rate > 0 else None
        return {"sim_time": p.time, "steps": p.steps, "frames": p.frames, "wall_time": wall,
                "seconds_left": left if left is not None and math.isfinite(left) else None}
