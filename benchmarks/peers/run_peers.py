"""sphflow against peer SPH codes (PySPH, SPlisHSPlasH) on the same scenes (issue: benchmark, part 3).

    bash benchmarks/peers/setup.sh                       # once: the peers' own venv, benchmarks/peers/.venv
    .venv/bin/python benchmarks/peers/run_peers.py --quick   # a few minutes
    .venv/bin/python benchmarks/peers/run_peers.py           # dx = 0.025, t = 0.3 s; Poiseuille to t = 20 s

Runs with the sphflow venv's python; every code runs in its own subprocess (the peers
with benchmarks/peers/.venv/bin/python), one at a time, with 1 and 2 threads.

Scenes (PySPH's examples, in PySPH's units, so that its example runs as shipped):

* 2D dam break: a 1 m x 2 m water column at the left wall of a tank 4 m long with walls
  4 m high, gravity 9.81, c0 = 10 sqrt(2 g H) = 62.6 m/s in every code, spacing ``dx``,
  to simulated time ``t``. sphflow: ``scenes.dam_break(column_width=1, column_height=2,
  tank_length=4)`` with its defaults (Wendland C2, h = 3 dx, alpha = 0.02, delta-SPH 0.1,
  dt <= 0.1 h / (c + |v|)). PySPH: ``pysph.examples.dam_break_2d`` with ``--scheme wcsph``
  (its default: Tait, PEC, adaptive dt) and ``--scheme edac`` (dt = 0.125 h / c0), through
  ``pysph_cases.py`` (which fixes the example's h and mass to follow --dx). SPlisHSPlasH:
  ``splash --no-gui`` on a 2D WCSPH scene written here (Becker & Teschner, stiffness
  rho0 c0^2 / 7, exponent 7, volume-map walls: no wall particles, fixed dt = 0.2 dx / c0,
  i.e. 0.1 x its kernel support 2 dx over c0, since its CFL rule ignores the sound speed).
* Poiseuille start-up (sphflow and PySPH): ``pysph.examples.poiseuille`` (transport
  velocity formulation, 60 particles across a 1 m channel 0.4 m long, rho0 = 1,
  nu = 0.01, F = 1e-5, Re = 0.0125) and ``scenes.poiseuille`` with the same parameters;
  L2 error of the fluid's u against the start-up series ``analytic.poiseuille_startup``.

Timing. ``process_s`` is the wall time of the whole subprocess (time.perf_counter around
it); the same run is also made to a very short time first (``startup_s``), and
``net_s = process_s - startup_s`` over ``net_steps = steps - short steps`` removes
start-up, compilation and setup. ``solve_s`` is each code's own solve time: sphflow's
``run()`` after an in-process warm-up, PySPH's ``solve()`` after setup, SPlisHSPlasH's
"Time sum: SimStep". Rates: particle-steps/s = particles x net_steps / net_s (all particles,
fluid and wall, as each code counts them; SPlisHSPlasH has no wall particles, so
fluid-particle-steps/s is given too), and simulated seconds per wall second =
(t - t_short) / net_s. Every ratio is peer / sphflow with the same thread count, from
the same invocation (> 1: the peer is faster or, for errors, less accurate).
OMP_WAIT_POLICY=PASSIVE is set for every code (``--wait-policy`` to change it): on a
busy 2-core machine, spinning OpenMP threads make 2-thread runs 17-30x slower.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PEERS_PY = HERE / ".venv" / "bin" / "python"
SPLASH = HERE / ".venv" / "bin" / "splash"
G, A_COL, H_COL = 9.81, 1.0, 2.0
C0 = 10 * math.sqrt(2 * G * H_COL)
POIS = dict(width=1.0, body_force=1e-5, nu=0.01)


def gldispatch() -> str | None:
    """The system's libGLdispatch (the wheel's bundled copy can crash at import)."""
    try:
        out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if "libGLdispatch.so.0" in line and "x86-64" in line:
                return line.split("=>")[-1].strip()
    except OSError:
        pass
    for p in ("/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0", "/lib/x86_64-linux-gnu/libGLdispatch.so.0"):
        if os.path.exists(p):
            return p
    return None


# --------------------------------------------------------------------------- one run


def run_process(cmd: list[str], env: dict, log: Path, timeout: float) -> tuple[float, int, str]:
    t0 = time.perf_counter()
    try:
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        rc, text = res.returncode, res.stdout + res.stderr
    except subprocess.TimeoutExpired as e:
        rc = -999
        text = (e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
    wall = time.perf_counter() - t0
    log.write_text(" ".join(cmd) + f"\n# rc={rc} wall={wall:.3f}\n" + text)
    return wall, rc, text


def parse_result(text: str) -> dict | None:
    for line in reversed(text.splitlines()):
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    return None


def splash_scene(path: Path, dx: float, t_end: float) -> float:
    """A 2D WCSPH dam break for SPlisHSPlasH matching the PySPH/sphflow one; returns dt."""
    r = dx / 2
    dt = 0.2 * dx / C0
    box = HERE / ".venv" / "bin" / "data" / "models" / "UnitBox.obj"
    scene = {
        "Configuration": {
            "sim2D": True, "particleRadius": r, "simulationMethod": 0, "gravitation": [0, -G, 0],
            "cflMethod": 0, "timeStepSize": dt, "stopAt": t_end, "boundaryHandlingMethod": 2,
            "enablePartioExport": False, "enableVTKExport": True, "dataExportFPS": 1.0 / t_end,
            "particleAttributes": "velocity;density",
            "WCSPH": {"stiffness": 1000.0 * C0**2 / 7.0, "exponent": 7},
        },
        "Materials": [{"id": "Fluid", "density0": 1000, "viscosityMethod": 1, "viscosity": 1e-6}],
        "RigidBodies": [{
            "geometryFile": str(box), "translation": [2, 2, 0], "scale": [4, 4, 1], "isDynamic": False,
            "isWall": True, "mapInvert": True, "mapThickness": 0.0, "mapResolution": [80, 80, 1],
        }],
        # regular lattice, first particle a radius from the walls: x = (i + 1/2) dx
        "FluidBlocks": [{"denseMode": 0, "start": [-r, -r, -0.5], "end": [A_COL, H_COL, 0.5]}],
    }
    path.write_text(json.dumps(scene, indent=1))
    return dt


def vtk_points(path: Path) -> np.ndarray:
    b = path.read_bytes()
    i = b.index(b"POINTS")
    j = b.index(b"\n", i)
    n = int(b[i:j].split()[1])
    return np.frombuffer(b[j + 1:j + 1 + 12 * n], dtype=">f4").reshape(n, 3)


def parse_splash(text: str, out_dir: Path) -> dict | None:
    fluid = re.search(r"Number of fluid particles: (\d+)", text)
    tot = re.search(r"Time sum: SimStep: ([\d.eE+-]+) ms", text)
    avg = re.search(r"Average time: SimStep: ([\d.eE+-]+) ms", text)
    tsum = re.search(r"Total number: Time step size: ([\d.eE+-]+)", text)
    if not (fluid and tot and avg and tsum):
        return None
    nb = re.search(r"Number of boundary particles: (\d+)", text)
    n_f = int(fluid.group(1))
    out = dict(code="splishsplash", particles=n_f + (int(nb.group(1)) if nb else 0), fluid=n_f,
               steps=int(round(float(tot.group(1)) / float(avg.group(1)))), t=float(tsum.group(1)),
               solve_s=float(tot.group(1)) / 1000)
    frames = sorted((out_dir / "vtk").glob("ParticleData_Fluid_*.vtk"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    if len(frames) > 1:  # the first frame is t = 0, the last t_end
        x0 = vtk_points(frames[0])[:, 0]
        out.update(front_x=float(vtk_points(frames[-1])[:, 0].max()), x0_min=float(x0.min()), x0_max=float(x0.max()))
    return out


def one_run(code: str, case: str, p: dict, t_end: float, threads: int, scratch: Path, env0: dict,
            timeout: float, tag: str) -> dict:
    env = dict(env0, OMP_NUM_THREADS=str(threads))
    work = scratch / f"{code}_{case}_{threads}t_{tag}"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    log = work / "run.log"
    if code == "sphflow":
        cmd = [sys.executable, str(HERE / "sphflow_case.py"), case, "--tf", repr(t_end), "--threads", str(threads)]
        cmd += ["--dx", repr(p["dx"])] if case == "dam_break" else ["--n-across", str(p["n_across"])]
        wall, rc, text = run_process(cmd, env, log, timeout)
        res = parse_result(text)
    elif code.startswith("pysph"):
        cmd = [str(PEERS_PY), str(HERE / "pysph_cases.py"), case, "--tf", repr(t_end), "--openmp",
               "--disable-output", "-d", str(work / "out"), "--pfreq", "100000000"]
        if case == "dam_break":
            cmd += ["--dx", repr(p["dx"]), "--scheme", code.split("-", 1)[1]]
        wall, rc, text = run_process(cmd, env, log, timeout)
        res = parse_result(text)
    else:  # splishsplash
        scene = work / "dam_break_2d.json"
        splash_scene(scene, p["dx"], t_end)
        lib = gldispatch()
        if lib:
            env["LD_PRELOAD"] = lib
        cmd = [str(SPLASH), "--no-gui", "--no-cache", "--output-dir", str(work / "out"), str(scene.resolve())]
        wall, rc, text = run_process(cmd, env, log, timeout)
        res = parse_splash(text, work / "out") if rc == 0 else None
    status = "ok" if (rc == 0 and res) else ("timeout" if rc == -999 else f"failed rc={rc}")
    if status != "ok":
        tail = " | ".join(text.strip().splitlines()[-3:])[-300:]
        print(f"  {code} {case} {threads}t {tag}: {status}: {tail}", flush=True)
    return dict(res or {}, process_s=wall, status=status, log=str(log))


# --------------------------------------------------------------------------- table


def measure(code: str, case: str, p: dict, t_end: float, t_short: float, threads: int, scratch: Path,
            env: dict, timeout: float, prime: bool = True) -> dict:
    load = os.getloadavg()[0]
    if prime:  # untimed: fills the compilation caches (PySPH's ~/.pysph, numba's) for this configuration
        one_run(code, case, p, t_short, threads, scratch, env, timeout, "prime")
    short = one_run(code, case, p, t_short, threads, scratch, env, timeout, "short")
    full = one_run(code, case, p, t_end, threads, scratch, env, timeout, "full") if short["status"] == "ok" else short
    row = dict(case=case, code=code, threads=threads, status=full["status"], particles=full.get("particles"),
               fluid=full.get("fluid"), steps=full.get("steps"), sim_s=full.get("t"),
               process_s=full["process_s"], startup_s=short["process_s"], solve_s=full.get("solve_s"),
               load_before=round(load, 2))
    if full["status"] == "ok":
        net_steps = full["steps"] - short["steps"]
        net = full["process_s"] - short["process_s"]
        row.update(net_s=net, net_steps=net_steps, dt_mean=full["t"] / full["steps"])
        if net > 0 and net_steps > 0:
            row["psteps_per_s"] = full["particles"] * net_steps / net
            row["fluid_psteps_per_s"] = full["fluid"] * net_steps / net
            row["sim_s_per_wall_s"] = (full["t"] - short["t"]) / net
        row["solve_psteps_per_s"] = full["particles"] * full["steps"] / full["solve_s"]
        row["solve_sim_s_per_wall_s"] = full["t"] / full["solve_s"]
        if case == "dam_break":
            # surge front against Martin & Moyce (1952), Z = z / a at T = t sqrt(2 g / a), with each
            # code's own initial column: a = x0_max - x0_min + dx (PySPH's block is 41 x 81 particles
            # for 40 x 80 spacings), z from the wall face x0_min - dx/2 to the front x_max + dx/2
            from sphflow.analytic import martin_moyce_front

            ref = martin_moyce_front()
            a = full["x0_max"] - full["x0_min"] + p["dx"]
            big_t = full["t"] * math.sqrt(2 * G / a)
            z_ref = float(np.interp(big_t, ref[:, 0], ref[:, 1]))
            row["front_Z"] = (full["front_x"] - full["x0_min"] + p["dx"]) / a
            row["front_Z_ref"] = z_ref
            row["column_a"] = a
            row["error"] = abs(row["front_Z"] / z_ref - 1)
            row["error_kind"] = "front |Z/Z_MM - 1|" + ("" if ref[0, 0] <= big_t <= ref[-1, 0] else " (T outside table)")
        else:
            from sphflow.analytic import poiseuille_startup

            if "y" in full:
                y, u = np.asarray(full["y"]), np.asarray(full["u"])
                u_ref = poiseuille_startup(y, full["t"], POIS["width"], POIS["body_force"], POIS["nu"])
                row["error"] = float(np.sqrt(np.sum((u - u_ref) ** 2) / np.sum(u_ref**2)))
            else:
                row["error"] = full.get("l2_error")
            row["error_kind"] = "L2 of u vs start-up series"
    print(f"  {code:16s} {case:10s} {threads}t  {row['status']:8s} n={row['particles']} steps={row['steps']} "
          f"net={row.get('net_s', float('nan')):.2f}s solve={row.get('solve_s') or float('nan'):.2f}s "
          f"psteps/s={row.get('psteps_per_s', float('nan')):,.0f} err={row.get('error', float('nan')):.3e} "
          f"load={load:.2f}", flush=True)
    return row


def add_ratios(rows: list[dict]) -> None:
    base = {(r["case"], r["threads"]): r for r in rows if r["code"] == "sphflow" and r["status"] == "ok"}
    for r in rows:
        b = base.get((r["case"], r["threads"]))
        for k, rk in (("psteps_per_s", "ratio_psteps"), ("fluid_psteps_per_s", "ratio_fluid_psteps"),
                      ("sim_s_per_wall_s", "ratio_sim_per_wall"), ("solve_psteps_per_s", "ratio_solve_psteps"),
                      ("solve_sim_s_per_wall_s", "ratio_solve_sim_per_wall"), ("error", "ratio_error")):
            if b and r.get(k) is not None and b.get(k):
                r[rk] = r[k] / b[k]


COLUMNS = ["case", "code", "threads", "status", "particles", "fluid", "steps", "sim_s", "dt_mean", "process_s",
           "startup_s", "net_s", "net_steps", "solve_s", "psteps_per_s", "fluid_psteps_per_s", "sim_s_per_wall_s",
           "solve_psteps_per_s", "solve_sim_s_per_wall_s", "error", "error_kind", "front_Z", "front_Z_ref", "column_a",
           "ratio_psteps", "ratio_fluid_psteps", "ratio_sim_per_wall", "ratio_solve_psteps",
           "ratio_solve_sim_per_wall", "ratio_error", "load_before"]


def fmt(v, key: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        if key.startswith("ratio"):
            return f"{v:.2f}"
        if key == "error":
            return f"{v:.2e}"
        if key.endswith("per_s") and "sim" not in key:
            return f"{v:,.0f}"
        if "sim_s_per" in key or key == "dt_mean":
            return f"{v:.3g}"
        return f"{v:.2f}"
    return f"{v:,}" if isinstance(v, int) else str(v)


def md_table(rows: list[dict], keys: list[str]) -> str:
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join(fmt(r.get(k), k) for k in keys) + " |" for r in rows]
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="coarser (dx = 0.04) and shorter (t = 0.1 s, Poiseuille 5 s)")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--codes", default="sphflow,pysph-wcsph,pysph-edac,splishsplash")
    ap.add_argument("--cases", default="dam_break,poiseuille")
    ap.add_argument("--out-dir", type=Path, default=HERE / "results", help="where peers.csv and peers.md go")
    ap.add_argument("--scratch", type=Path, default=Path("/tmp/peers_run"), help="per-run logs and output")
    ap.add_argument("--wait-policy", default="PASSIVE", help="OMP_WAIT_POLICY for every code ('' leaves it unset)")
    ap.add_argument("--timeout", type=float, default=900.0, help="per subprocess [s]")
    args = ap.parse_args()
    if not PEERS_PY.exists():
        sys.exit(f"{PEERS_PY} missing: run bash benchmarks/peers/setup.sh first")
    threads = [int(t) for t in args.threads.split(",")]
    codes = args.codes.split(",")
    if args.quick:
        dam = dict(dx=0.04, t=0.1, t_short=0.005)
        pois = dict(n_across=60, t=5.0, t_short=0.1)
    else:
        dam = dict(dx=0.025, t=0.3, t_short=0.005)
        pois = dict(n_across=60, t=20.0, t_short=0.1)
    env = dict(os.environ)
    env.pop("OMP_NUM_THREADS", None)
    if args.wait_policy:
        env["OMP_WAIT_POLICY"] = args.wait_policy
    args.scratch.mkdir(parents=True, exist_ok=True)
    rows = []
    t_start = time.perf_counter()
    for case in args.cases.split(","):
        p = dam if case == "dam_break" else pois
        if case == "dam_break":
            case_codes = codes
        else:  # PySPH's Poiseuille example has one scheme (TVF); SPlisHSPlasH has no periodic channel here
            case_codes = [c for c in ("sphflow", "pysph-tvf") if c == "sphflow" or any(k.startswith("pysph") for k in codes)]
        for th in threads:
            for code in case_codes:
                rows.append(measure(code, case, p, p["t"], p["t_short"], th, args.scratch, env, args.timeout,
                                    prime=(th == threads[0])))
    add_ratios(rows)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    with (args.out_dir / "peers.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    import numba

    versions = subprocess.run([str(PEERS_PY), "-c", "import importlib.metadata as m; print(', '.join(p + ' ' + "
                               "m.version(p) for p in ('pysph', 'pysplishsplash', 'numpy', 'cython')))"],
                              capture_output=True, text=True).stdout.strip()
    main_keys = ["code", "threads", "status", "particles", "fluid", "steps", "net_s", "psteps_per_s",
                 "sim_s_per_wall_s", "error", "ratio_psteps", "ratio_fluid_psteps", "ratio_sim_per_wall", "ratio_error"]
    time_keys = ["code", "threads", "front_Z", "front_Z_ref", "sim_s", "dt_mean", "process_s", "startup_s", "net_s", "solve_s",
                 "solve_psteps_per_s", "ratio_solve_psteps", "ratio_solve_sim_per_wall", "load_before"]
    text = [f"# sphflow against peer SPH codes ({'quick' if args.quick else 'normal'} mode)\n",
            f"Machine: {platform.machine()}, {os.cpu_count()} cores, load average at start of each run in "
            f"`load_before`; numba {numba.__version__}; peers: {versions}; OMP_WAIT_POLICY={args.wait_policy or 'unset'}. "
            f"Total time {time.perf_counter() - t_start:.0f} s.\n",
            "Ratios are peer / sphflow at the same thread count, from this invocation (rates > 1: the peer is "
            "faster; error > 1: the peer is less accurate). Rates use all particles, fluid and wall, and the wall "
            "time of the run less that of a very short run of the same configuration (start-up, compilation and "
            "setup removed); `solve_*` use each code's own solve-loop time instead.\n"]
    for case in args.cases.split(","):
        sub = [r for r in rows if r["case"] == case]
        if not sub:
            continue
        if case == "dam_break":
            text.append(f"## 2D dam break (1 m x 2 m column, 4 m tank), dx = {dam['dx']}, t = {dam['t']} s\n\n"
                        "Error: |Z / Z_MM - 1|, the surge front Z = z / a against Martin & Moyce (1952) at "
                        f"T = t sqrt(2 g / a) (about {dam['t'] * math.sqrt(2 * G):.3f}), a and z from each code's own "
                        "initial column (PySPH's is 41 x 81 particles, 1.025 m wide).\n")
        else:
            text.append(f"## Poiseuille start-up (PySPH's example: 1 m, nu = 0.01, F = 1e-5, Re = 0.0125), "
                        f"{pois['n_across']} across, t = {pois['t']} s\n\nError: L2 of u against the start-up series.\n")
        text.append(md_table(sub, main_keys) + "\n\nTimings:\n\n" + md_table(sub, time_keys) + "\n")
    (args.out_dir / "peers.md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
