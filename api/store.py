"""The run records: one SQLite database (WAL) under ``runs/``, shared by the API and the workers.

The ``runs`` table is also the queue: a worker claims the oldest queued run inside an
immediate transaction, so two workers never take the same run, and nothing in memory
needs to survive a restart. Each call opens its own short-lived connection, which
keeps the store safe to use from threads and processes alike.
"""

from __future__ import annotations

import json
import os
import re
import socket
import sqlite3
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

from sphflow.run_status import CANCELLED, FAILED, FINAL, QUEUED, RUNNING

RUN_ID = re.compile(r"^[0-9a-f]{32}$")
# columns added after the first release: added to an older database on open (nothing is lost)
# (compile_s: while the run's worker compiles its path on a cold cache, the expected seconds, 0 when
# none is recorded; NULL otherwise: api.worker._Watch.starting; file_sig: the file's inode, size and
# mtime when file_problem was last found: api.results.recheck)
_ADDED_COLUMNS = {"est_bytes": "INTEGER NOT NULL DEFAULT 0", "file_problem": "TEXT NOT NULL DEFAULT ''",
                  "compile_s": "REAL", "file_sig": "TEXT NOT NULL DEFAULT ''"}
#: a worker's states in the ``workers`` table: loading or compiling the engine before its first claim, then taking runs
WARMING, READY = "warming", "ready"


class QueueFull(Exception):
    """The queue cap or the disk budget would be passed; ``reason`` says which and by how much."""

    def __init__(self, reason: str, kind: str):
        super().__init__(reason)
        self.reason, self.kind = reason, kind

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    status TEXT NOT NULL,
    name TEXT NOT NULL,
    spec TEXT NOT NULL,
    particles INTEGER NOT NULL,
    t_end REAL NOT NULL,
    max_wall_time_s REAL NOT NULL,
    created REAL NOT NULL,
    started REAL,
    finished REAL,
    sim_time REAL NOT NULL DEFAULT 0,
    steps INTEGER NOT NULL DEFAULT 0,
    frames INTEGER NOT NULL DEFAULT 0,
    wall_time REAL NOT NULL DEFAULT 0,
    eta_s REAL,  -- the estimated wall time left [s] (seconds_left); the column keeps its first name
    failure_reason TEXT NOT NULL DEFAULT '',
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    attempts INTEGER NOT NULL DEFAULT 0,
    worker TEXT,
    heartbeat REAL,
    sweep_id TEXT,
    sweep_index INTEGER,
    est_bytes INTEGER NOT NULL DEFAULT 0,  -- the admission's bound on the trajectory's size [bytes]
    file_problem TEXT NOT NULL DEFAULT ''  -- what a read found wrong with the run's file, if anything
);
CREATE INDEX IF NOT EXISTS runs_status ON runs (status, seq);
CREATE TABLE IF NOT EXISTS workers (
    name TEXT PRIMARY KEY,  -- local:<host>:<pid>
    state TEXT NOT NULL,  -- warming (loading or compiling the engine before its first claim) or ready
    compile_s REAL,  -- while warming on a cold cache: the expected compile seconds; NULL when loading cached code
    since REAL NOT NULL  -- when it entered the state (epoch seconds)
);
CREATE TABLE IF NOT EXISTS sweeps (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    base TEXT NOT NULL,
    grid TEXT NOT NULL,
    points INTEGER NOT NULL
);
"""


def worker_name(kind: str = "local") -> str:
    """``local:<host>:<pid>`` for a worker process; the reaper checks the pid on the same host."""
    return f"{kind}:{socket.gethostname()}:{os.getpid()}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie (exited, not yet reaped by its parent) is dead for our purpose
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


class RunStore:
    """Run and sweep records in ``<runs_dir>/runs.sqlite``; run files in ``<runs_dir>/<id>/``."""

    def __init__(self, runs_dir: str | Path):
        self.runs_dir = Path(runs_dir).resolve()
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.runs_dir / "runs.sqlite"
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript(_SCHEMA)
            have = {r["name"] for r in db.execute("PRAGMA table_info(runs)")}
            for name, decl in _ADDED_COLUMNS.items():
                if name not in have:
                    db.execute(f"ALTER TABLE runs ADD COLUMN {name} {decl}")

    @contextmanager
    def _connect(self):
        db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        db.row_factory = sqlite3.Row
        db.execute("PRAGMA busy_timeout=30000")
        try:
            yield db
        finally:
            db.close()

    # ------------------------------------------------------------ paths

    def folder(self, run_id: str) -> Path:
        """The run's own folder; refuses anything that is not a run id (no path can escape)."""
        if not RUN_ID.match(run_id):
            raise KeyError(run_id)
        path = (self.runs_dir / run_id).resolve()
        if path.parent != self.runs_dir:
            raise KeyError(run_id)
        return path

    def trajectory(self, run_id: str) -> Path:
        return self.folder(run_id) / "trajectory.nc"

    # ------------------------------------------------------------ records

    def create(self, spec_json: str, *, name: str, particles: int, t_end: float, max_wall_time_s: float,
               sweep_id: str | None = None, sweep_index: int | None = None, est_bytes: int = 0,
               max_queued: int | None = None, max_reserved_bytes: int | None = None) -> dict:
        """Store and queue one run (see :meth:`create_runs`); returns its record."""
        entry = dict(spec_json=spec_json, name=name, particles=particles, t_end=t_end,
                     max_wall_time_s=max_wall_time_s, sweep_index=sweep_index, est_bytes=est_bytes)
        return self.create_runs([entry], sweep=None if sweep_id is None else (sweep_id, None), max_queued=max_queued,
                                max_reserved_bytes=max_reserved_bytes)[0]

    def create_runs(self, entries: list[dict], *, sweep: tuple[str, dict | None] | None = None,
                    max_queued: int | None = None, max_reserved_bytes: int | None = None) -> list[dict]:
        """Store and queue runs (and their sweep) all at once, or none: raises :class:`QueueFull`.

        The caps are checked and the rows inserted in one immediate transaction, so
        concurrent submissions cannot pass them together: ``max_queued`` bounds the queued
        runs, ``max_reserved_bytes`` the summed size bounds of queued and running runs.
        ``sweep`` is ``(id, None)`` for runs of an existing sweep or ``(id, {base, grid,
        points})`` to create it in the same transaction."""
        ids = [uuid.uuid4().hex for _ in entries]
        folders = [self.folder(i) for i in ids]
        for folder, e in zip(folders, entries):
            folder.mkdir()
            # the spec is kept beside the results too, so a folder explains itself
            (folder / "spec.json").write_text(e["spec_json"])
        now = time.time()
        try:
            with self._connect() as db:
                db.execute("BEGIN IMMEDIATE")
                try:
                    self._check_caps(db, entries, max_queued, max_reserved_bytes)
                    if sweep is not None and sweep[1] is not None:
                        db.execute("INSERT INTO sweeps (id, created, base, grid, points) VALUES (?, ?, ?, ?, ?)",
                                   (sweep[0], now, json.dumps(sweep[1]["base"]), json.dumps(sweep[1]["grid"]),
                                    sweep[1]["points"]))
                    for run_id, e in zip(ids, entries):
                        db.execute(
                            "INSERT INTO runs (id, seq, status, name, spec, particles, t_end, max_wall_time_s, created, "
                            "sweep_id, sweep_index, est_bytes) "
                            "VALUES (?, (SELECT COALESCE(MAX(seq), 0) + 1 FROM runs), ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                            (run_id, QUEUED, e["name"], e["spec_json"], e["particles"], e["t_end"],
                             e["max_wall_time_s"], now, sweep[0] if sweep else None, e.get("sweep_index"),
                             int(e.get("est_bytes", 0))))
                    db.execute("COMMIT")
                except BaseException:
                    db.execute("ROLLBACK")
                    raise
        except BaseException:
            for folder in folders:  # refused or failed: no folder without its record
                (folder / "spec.json").unlink(missing_ok=True)
                folder.rmdir()
            raise
        return [self.get(i) for i in ids]

    @staticmethod
    def _check_caps(db, entries: list[dict], max_queued: int | None, max_reserved_bytes: int | None) -> None:
        if max_queued is not None:
            queued = db.execute("SELECT COUNT(*) FROM runs WHERE status = ?", (QUEUED,)).fetchone()[0]
            if queued + len(entries) > max_queued:
                raise QueueFull(f"{queued} runs are queued and the limit is {max_queued}"
                                + (f"; this sweep adds {len(entries)}" if len(entries) > 1 else "")
                                + ": retry when some have started", "queue")
        if max_reserved_bytes is not None:
            reserved = db.execute("SELECT COALESCE(SUM(est_bytes), 0) FROM runs WHERE status IN (?, ?)",
                                  (QUEUED, RUNNING)).fetchone()[0]
            asked = sum(int(e.get("est_bytes", 0)) for e in entries)
            if reserved + asked > max_reserved_bytes:
                raise QueueFull(f"the disk budget of the runs folder is spent: {asked / 1e6:,.1f} MB asked, "
                                f"{max(max_reserved_bytes - reserved, 0) / 1e6:,.1f} MB left after the runs on disk "
                                f"and the {reserved / 1e6:,.1f} MB reserved by queued and running runs; delete "
                                "finished runs or wait for runs to end", "disk")

    def reserved_bytes(self) -> int:
        """The summed size bounds of queued and running runs."""
        with self._connect() as db:
            return db.execute("SELECT COALESCE(SUM(est_bytes), 0) FROM runs WHERE status IN (?, ?)",
                              (QUEUED, RUNNING)).fetchone()[0]

    def note_file_problem(self, run_id: str, problem: str, signature: str) -> None:
        """Record what a read found wrong with the run's file ("" nothing), and the file it found it in."""
        with self._connect() as db:
            db.execute("UPDATE runs SET file_problem = ?, file_sig = ? WHERE id = ? AND (file_problem != ? OR "
                       "file_sig != ?)", (problem, signature, run_id, problem, signature))

    def get(self, run_id: str) -> dict | None:
        if not RUN_ID.match(run_id):
            return None
        with self._connect() as db:
            row = db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return dict(row) if row else None

    def list(self, status: str | None = None, limit: int = 50, offset: int = 0, *, name: str | None = None,
             text: str | None = None) -> tuple[list[dict], int]:
        """Runs newest first; ``name`` the scenario's name, ``text`` a part of the id, name or spec."""
        clauses, args = [], []
        if status:
            clauses.append("status = ?")
            args.append(status)
        if name:
            clauses.append("name = ?")
            args.append(name)
        if text:
            clauses.append("(instr(id, ?) OR instr(lower(name), ?) OR instr(lower(spec), ?))")
            args += [text.lower()] * 3
        where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        with self._connect() as db:
            total = db.execute(f"SELECT COUNT(*) FROM runs {where}", args).fetchone()[0]
            rows = db.execute(f"SELECT * FROM runs {where} ORDER BY seq DESC LIMIT ? OFFSET ?",
                              [*args, limit, offset]).fetchall()
        return [dict(r) for r in rows], total

    def names(self) -> list[str]:
        """The scenario names of the runs, for a filter."""
        with self._connect() as db:
            return [r[0] for r in db.execute("SELECT DISTINCT name FROM runs ORDER BY name")]

    def get_many(self, run_ids: list[str]) -> list[dict]:
        """The records of these runs, in the order given (unknown ids left out)."""
        found = {}
        ids = [i for i in run_ids if RUN_ID.match(i)]
        if ids:
            with self._connect() as db:
                rows = db.execute(f"SELECT * FROM runs WHERE id IN ({', '.join('?' * len(ids))})", ids).fetchall()
            found = {r["id"]: dict(r) for r in rows}
        return [found[i] for i in ids if i in found]

    def count(self, status: str) -> int:
        with self._connect() as db:
            return db.execute("SELECT COUNT(*) FROM runs WHERE status = ?", (status,)).fetchone()[0]

    # ------------------------------------------------------------ the queue

    def claim(self, worker: str) -> dict | None:
        """Take the oldest queued run for ``worker``; None when the queue is empty."""
        with self._connect() as db:
            db.execute("BEGIN IMMEDIATE")
            try:
                row = db.execute("SELECT id FROM runs WHERE status = ? ORDER BY seq LIMIT 1", (QUEUED,)).fetchone()
                if row is None:
                    db.execute("COMMIT")
                    return None
                now = time.time()
                db.execute("UPDATE runs SET status = ?, started = ?, worker = ?, heartbeat = ?, compile_s = NULL, "
                           "attempts = attempts + 1 WHERE id = ?", (RUNNING, now, worker, now, row["id"]))
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise
        return self.get(row["id"])

    def progress(self, run_id: str, *, sim_time: float, steps: int, frames: int, wall_time: float,
                 seconds_left: float | None) -> bool:
        """Record progress and the heartbeat; returns whether the run should stop.

        It should when a cancel was requested, and also when the record is no longer
        running (the reaper failed it while the worker was silent): nobody waits for it."""
        with self._connect() as db:
            db.execute("UPDATE runs SET sim_time = ?, steps = ?, frames = ?, wall_time = ?, eta_s = ?, heartbeat = ? "
                       "WHERE id = ? AND status = ?",
                       (sim_time, steps, frames, wall_time, seconds_left, time.time(), run_id, RUNNING))
            row = db.execute("SELECT cancel_requested, status FROM runs WHERE id = ?", (run_id,)).fetchone()
        return bool(row is None or row[0] or row[1] != RUNNING)

    def note_compiling(self, run_id: str, seconds: float) -> None:
        """The run's worker compiles its path first (a cold cache), for about ``seconds`` (0: unknown)."""
        with self._connect() as db:
            db.execute("UPDATE runs SET compile_s = ? WHERE id = ? AND status = ?", (float(seconds), run_id, RUNNING))

    def touch(self, run_id: str) -> None:
        """The heartbeat alone: the worker is alive (it may be compiling or writing)."""
        with self._connect() as db:
            db.execute("UPDATE runs SET heartbeat = ? WHERE id = ? AND status = ?", (time.time(), run_id, RUNNING))

    def finish(self, run_id: str, status: str, *, reason: str = "", **counters) -> None:
        """Final status of a running run, with the last counters (sim_time, steps, frames, wall_time)."""
        if status not in FINAL:
            raise ValueError(f"status {status!r}: a finished run is one of {', '.join(FINAL)}")
        sets = ", ".join(f"{k} = ?" for k in counters)
        with self._connect() as db:
            db.execute(f"UPDATE runs SET status = ?, finished = ?, failure_reason = ?, eta_s = NULL"
                       f"{', ' + sets if sets else ''} WHERE id = ? AND status = ?",
                       (status, time.time(), reason, *counters.values(), run_id, RUNNING))

    def settle(self, run_id: str, *, frames: int, sim_time: float, steps: int) -> None:
        """The counters of an ended run made those of its file (the reaper ended it while its writer
        was gone or stalled, so the file holds frames no progress record counted)."""
        with self._connect() as db:
            db.execute(f"UPDATE runs SET frames = ?, sim_time = ?, steps = ? WHERE id = ? AND status IN "
                       f"({', '.join('?' * len(FINAL))})", (frames, sim_time, steps, run_id, *FINAL))

    def requeue(self, run_id: str, max_attempts: int | None = None) -> str | None:
        """Put a run whose worker was asked to stop back at the head of the queue.

        A run whose cancel was already requested is cancelled instead, and one started
        ``max_attempts`` times already fails (it is not retried without end across
        restarts). Returns the new status."""
        now = time.time()
        with self._connect() as db:
            db.execute("UPDATE runs SET status = ?, finished = ?, failure_reason = ? "
                       "WHERE id = ? AND status = ? AND cancel_requested = 1",
                       (CANCELLED, now, "cancelled on request while its worker stopped", run_id, RUNNING))
            if max_attempts is not None:
                db.execute("UPDATE runs SET status = ?, finished = ?, eta_s = NULL, failure_reason = "
                           "'its worker was stopped ' || attempts || ' times before the run could finish "
                           "(the limit is " + str(int(max_attempts)) + " attempts)' "
                           "WHERE id = ? AND status = ? AND attempts >= ?", (FAILED, now, run_id, RUNNING, max_attempts))
            db.execute("UPDATE runs SET status = ?, started = NULL, worker = NULL, heartbeat = NULL, "
                       "sim_time = 0, steps = 0, frames = 0, wall_time = 0, eta_s = NULL, compile_s = NULL "
                       "WHERE id = ? AND status = ?", (QUEUED, run_id, RUNNING))
        record = self.get(run_id)
        return record["status"] if record else None

    def running_on(self, worker: str) -> list[str]:
        """Ids of the runs a worker holds."""
        with self._connect() as db:
            rows = db.execute("SELECT id FROM runs WHERE status = ? AND worker = ?", (RUNNING, worker)).fetchall()
        return [r["id"] for r in rows]

    def cancel(self, run_id: str) -> str | None:
        """Cancel: a queued run is cancelled at once, a running one is asked to stop.

        Returns the status after the request (None for an unknown run)."""
        now = time.time()
        with self._connect() as db:
            db.execute("BEGIN IMMEDIATE")
            row = db.execute("SELECT status FROM runs WHERE id = ?", (run_id,)).fetchone()
            if row is None:
                db.execute("COMMIT")
                return None
            if row["status"] == QUEUED:
                db.execute("UPDATE runs SET status = ?, finished = ?, failure_reason = ? WHERE id = ?",
                           (CANCELLED, now, "cancelled before it started", run_id))
            elif row["status"] == RUNNING:
                db.execute("UPDATE runs SET cancel_requested = 1 WHERE id = ?", (run_id,))
            db.execute("COMMIT")
        return self.get(run_id)["status"]

    def reap(self, *, stale_after_s: float, dead_kinds: tuple[str, ...] = ()) -> list[str]:
        """Mark failed every running run whose worker is gone; returns their ids.

        Gone: a local worker on this host whose process no longer exists, any worker
        silent for ``stale_after_s``, or a worker of one of ``dead_kinds`` (on service
        start: ``dask``, whose futures died with the previous service)."""
        host = socket.gethostname()
        now = time.time()
        failed = []
        with self._connect() as db:
            rows = db.execute("SELECT id, worker, heartbeat FROM runs WHERE status = ?", (RUNNING,)).fetchall()
        for row in rows:
            kind, _, rest = (row["worker"] or "").partition(":")
            wh, _, pid = rest.partition(":")
            reason = None
            if kind in dead_kinds:
                reason = f"the service restarted while the run was on the {kind} cluster ({rest})"
            elif kind == "local" and wh == host and pid.isdigit() and not _pid_alive(int(pid)):
                reason = f"its worker process {pid} died while running it"
            elif row["heartbeat"] is not None and now - row["heartbeat"] > stale_after_s:
                reason = f"its worker {row['worker']} fell silent for over {stale_after_s:g} s"
            if reason:
                with self._connect() as db:
                    # only if nobody claimed or beat it since it was read
                    cur = db.execute("UPDATE runs SET status = ?, finished = ?, failure_reason = ?, "
                                     "eta_s = NULL WHERE id = ? AND status = ? AND worker IS ? "
                                     "AND heartbeat IS ?",
                                     (FAILED, now, reason, row["id"], RUNNING, row["worker"], row["heartbeat"]))
                if cur.rowcount:
                    failed.append(row["id"])
        return failed

    # ------------------------------------------------------------ workers

    def set_worker(self, name: str, state: str, compile_s: float | None = None) -> None:
        """Record a worker's state (:data:`WARMING` or :data:`READY`) and, while it compiles, the expected seconds."""
        with self._connect() as db:
            db.execute("INSERT INTO workers (name, state, compile_s, since) VALUES (?, ?, ?, ?) "
                       "ON CONFLICT (name) DO UPDATE SET state = excluded.state, compile_s = excluded.compile_s, "
                       "since = excluded.since", (name, state, compile_s, time.time()))

    def remove_worker(self, name: str) -> None:
        with self._connect() as db:
            db.execute("DELETE FROM workers WHERE name = ?", (name,))

    def workers(self) -> list[dict]:
        """The workers' states, oldest first; those of local worker processes gone from this host are
        dropped (a worker killed hard leaves its row)."""
        host = socket.gethostname()
        with self._connect() as db:
            rows = [dict(r) for r in db.execute("SELECT * FROM workers ORDER BY since")]
        live = []
        for row in rows:
            kind, _, rest = row["name"].partition(":")
            wh, _, pid = rest.partition(":")
            if kind == "local" and wh == host and pid.isdigit() and not _pid_alive(int(pid)):
                self.remove_worker(row["name"])
                continue
            live.append(row)
        return live

    # ------------------------------------------------------------ sweeps

    def bytes_on_disk(self) -> int:
        """Bytes of every file in the runs folder (the database and every run's folder)."""
        total = 0
        for entry in os.scandir(self.runs_dir):
            try:
                if entry.is_dir(follow_symlinks=False):
                    total += sum(f.stat(follow_symlinks=False).st_size for f in os.scandir(entry.path)
                                 if f.is_file(follow_symlinks=False))
                elif entry.is_file(follow_symlinks=False):
                    total += entry.stat(follow_symlinks=False).st_size
            except OSError:  # a folder removed while counting
                continue
        return total

    def get_sweep(self, sweep_id: str) -> dict | None:
        if not RUN_ID.match(sweep_id):
            return None
        with self._connect() as db:
            row = db.execute("SELECT * FROM sweeps WHERE id = ?", (sweep_id,)).fetchone()
            if row is None:
                return None
            runs = db.execute("SELECT * FROM runs WHERE sweep_id = ? ORDER BY sweep_index", (sweep_id,)).fetchall()
        out = dict(row)
        out["base"] = json.loads(out["base"])
        out["grid"] = json.loads(out["grid"])
        out["runs"] = [dict(r) for r in runs]
        return out
