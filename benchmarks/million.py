"""A 3D dam break of a million particles through the service (issue 35, part 5), and the checks
that its frames read back.

    python benchmarks/million.py service [--port 8011] [--runs-dir /tmp/million-runs]
    python benchmarks/million.py check RUN.nc            # ds.sph and the ParaView export read the frames

The command-line run of the same scene is (README, "A million particles")::

    /usr/bin/time -v sphflow run dam_break --set dim=3 --set column_width=0.5 --set dx=0.008303344391818712 \\
        --set t_end=0.05 --set output_interval=0.01 --set output_precision=float32 --set output_compression=1

``service`` starts ``sphflow serve`` with one worker (``SPHFLOW_MAX_PARTICLES`` raised to 1.1e6: the
default cap is 250,000), submits the scene, polls ``GET /runs/{id}`` every second (the answer's
latency and the progress it gives are recorded), samples the worker's resident memory, downloads the
trajectory when the run ends and runs ``check`` on it. ``check`` opens the file with
:func:`sphflow.open_run`, reads each frame through ``ds.sph`` and writes the ParaView series of the
last frame. Prints one JSON line of figures; writes ``benchmarks/results/million_<mode>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
A = 0.5  # column width [m]; with dx below: 1,023,468 particles (432,000 fluid)
DX = 0.008303344391818712
OVERRIDES = {"dim": 3, "column_width": A, "dx": DX, "t_end": 0.05, "output_interval": 0.01,
             "output_precision": "float32", "output_compression": 1}


def _rss_of_workers() -> dict[int, int]:
    """Peak resident set (VmHWM, bytes) of every worker process now alive (``sphflow worker``, ``-m api.worker``)."""
    out = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            if "api.worker" not in cmd and not ("sphflow" in cmd and " worker" in cmd):
                continue
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    out[int(pid)] = int(line.split()[1]) * 1024
        except OSError:
            continue
    return out


def check(path: str) -> dict:
    """Read every frame through ``ds.sph`` and export the last one for ParaView."""
    import sphflow
    from sphflow.export import export_vtk

    t = time.perf_counter()
    ds = sphflow.open_run(path)
    read_s = time.perf_counter() - t
    fronts = [float(v) for v in ds.sph.front("x").values]  # the fluid's largest x per frame
    rows = [len(ds.sph.frame(k)) for k in range(ds.sizes["time"])]  # every frame as a table
    energy = ds.sph.energy()
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        written = export_vtk(path, Path(tmp) / "vtk", every=max(1, ds.sizes["time"] - 1))
        export_s = time.perf_counter() - t
        files = sorted(p.name for p in Path(tmp, "vtk").iterdir())
        vtk_bytes = sum(p.stat().st_size for p in Path(tmp, "vtk").iterdir())
    size = os.path.getsize(path)
    frames = ds.sizes["time"]
    return {"file": str(path), "frames": frames, "particles": ds.sizes["particle"], "file_bytes": size,
            "bytes_per_frame": size / frames, "open_s": read_s, "front_x_m": fronts,
            "status": ds.attrs.get("status"), "steps": int(ds.attrs.get("steps", -1)),
            "wall_time_s": float(ds.attrs.get("wall_time_s", -1)), "frame_rows": rows,
            "kinetic_energy_J": [float(v) for v in energy["kinetic"].values] if "kinetic" in energy else None,
            "vtk_files": files[:4] + (["..."] if len(files) > 4 else []), "vtk_bytes": vtk_bytes, "export_s": export_s,
            "written": str(written)[:200]}


def service(port: int, runs_dir: str) -> dict:
    import httpx

    env = {**os.environ, "SPHFLOW_MAX_PARTICLES": "1100000", "SPHFLOW_RUNS_DIR": runs_dir}
    serve = subprocess.Popen([sys.executable, "-m", "sphflow", "serve", "--port", str(port), "--workers", "1",
                              "--runs-dir", runs_dir], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    latencies, polls, peak = [], [], 0
    try:
        with httpx.Client(base_url=base, timeout=30.0) as client:
            for _ in range(300):
                try:
                    health = client.get("/health").json()
                    if health.get("warm", True):
                        break
                except httpx.HTTPError:
                    pass
                time.sleep(1.0)
            r = client.post("/runs", json={"scene": "dam_break", "overrides": OVERRIDES})
            r.raise_for_status()
            run_id = r.json()["id"]
            t0 = time.perf_counter()
            while True:
                t = time.perf_counter()
                rec = client.get(f"/runs/{run_id}").json()
                latencies.append(time.perf_counter() - t)
                peak = max([peak, *_rss_of_workers().values()])
                polls.append({"t": round(t - t0, 1), "status": rec["status"], "progress": rec.get("progress")})
                if rec["status"] not in ("queued", "running"):
                    break
                time.sleep(1.0)
            wall = time.perf_counter() - t0
            out = Path(runs_dir) / f"{run_id}-download.nc"
            t = time.perf_counter()
            with client.stream("GET", f"/runs/{run_id}/trajectory.nc") as resp, out.open("wb") as fh:
                for chunk in resp.iter_bytes():
                    fh.write(chunk)
            download_s = time.perf_counter() - t
    finally:
        serve.terminate()
        serve.wait(timeout=60)
    latencies.sort()
    progressed = [p for p in polls if p["status"] == "running" and p["progress"]]
    return {"run_id": run_id, "status": rec["status"], "failure_reason": rec.get("failure_reason"),
            "submit_to_end_s": wall, "worker_peak_rss_bytes": peak, "worker_peak_rss_per_particle": peak / 1_023_468,
            "polls": len(latencies), "poll_latency_median_s": latencies[len(latencies) // 2],
            "poll_latency_max_s": latencies[-1], "download_s": download_s,
            "progress_samples": progressed[:: max(1, len(progressed) // 8)][:10], "check": check(str(out))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("service", "check"))
    ap.add_argument("path", nargs="?")
    ap.add_argument("--port", type=int, default=8011)
    ap.add_argument("--runs-dir", default=str(Path(tempfile.gettempdir()) / "million-runs"))
    args = ap.parse_args()
    result = service(args.port, args.runs_dir) if args.mode == "service" else check(args.path)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"million_{args.mode}.json").write_text(json.dumps(result, indent=1, default=str))
    print(json.dumps(result, default=str))


if __name__ == "__main__":
    main()
