"""Command line: ``sphflow run``, ``scenes``, ``compile``, ``render``, ``export``, ``serve``,
``worker`` (also as ``python -m sphflow``).

    sphflow run dam_break -o runs/dam.nc --set dx=0.004 --set kernel=sextic
    sphflow compile             # fill the compiled cache for every path a run may take
    sphflow compile --list      # the paths, cached or not, and their expected compile times
    sphflow serve --port 8000 --workers 2   # the run service with its local workers
    sphflow worker --runs-dir runs           # workers alone, beside a running service
    sphflow run my_spec.json --set numerics.cfl=0.05 --set t_end=0.2
    sphflow scenes              # list the built-in scenes
    sphflow scenes poiseuille   # print a scene's default spec as JSON
    sphflow export runs/dam.nc --vtk -o runs/dam-vtk   # a ParaView time series

``--set`` values are read as JSON when they parse (numbers, lists, objects, true/false)
and as strings otherwise. For a scene, a plain key is a keyword of the scene function
and a dotted key (``numerics.cfl``) a path into the resulting spec; for a spec file every
key is a path into the spec.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from pathlib import Path

from pydantic import ValidationError

from sphflow import scenes as scene_module
from sphflow.fields import OUTPUT_FIELDS
from sphflow.overrides import OverrideError, from_scene, with_paths
from sphflow.engine.status import LIMIT_NAMES
from sphflow.render import FIELDS as RENDER_FIELDS
from sphflow.runner import SimulationError, run
from sphflow.numerics import resolve
from sphflow.spec import Scenario

RUNS = Path("runs")


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _parse_sets(items: list[str]) -> list[tuple[str, object]]:
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"error: --set expects key=value, got {item!r}")
        out.append((key.strip(), _value(value)))
    return out


def build_scenario(target: str, sets: list[tuple[str, object]]) -> Scenario:
    """A scenario from a scene name or a JSON spec file, with ``--set`` overrides applied."""
    if target in scene_module.SCENES:
        return from_scene(target, dict(sets))
    path = Path(target)
    if not path.exists():
        raise SystemExit(
            f"error: {target!r} is neither a built-in scene ({', '.join(scene_module.SCENES)}) nor a file"
        )
    return with_paths(json.loads(path.read_text()), dict(sets))


def _format_validation(err: ValidationError) -> str:
    lines = [f"invalid scenario ({err.error_count()} error{'s' if err.error_count() > 1 else ''}):"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(spec)"
        lines.append(f"  {loc}: {e['msg']}")
    return "\n".join(lines)


def cmd_run(args) -> int:
    try:
        scenario = build_scenario(args.target, _parse_sets(args.set))
    except ValidationError as err:
        print(_format_validation(err), file=sys.stderr)
        return 2
    except OverrideError as err:
        print(f"error: --set {err.key}: {err.reason}", file=sys.stderr)
        return 2
    except TypeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    output = Path(args.output) if args.output else RUNS / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}.nc"
    print(f"sphflow: running {scenario.name} ({scenario.dim}D) to t = {scenario.t_end:g} s -> {output}", file=sys.stderr)
    try:
        ds = run(scenario, output=output, progress=not args.quiet)
    except SimulationError as err:
        print(f"sphflow: run failed: {err.reason}\nframes written so far are kept in {output}", file=sys.stderr)
        return 1
    a = ds.attrs
    print(f"sphflow: numerics {a['numerics_choice']}; {a['threads']} thread(s), the {a['build']} build; "
          f"resolved: {a['numerics']}", file=sys.stderr)
    print(
        f"sphflow: {a['status']}: {ds.sizes['particle']} particles, {a['steps']} steps, {a['frames']} frames, "
        f"{a['wall_time_s']:.1f} s wall ({ds.sizes['particle'] * a['steps'] / max(a['wall_time_s'], 1e-9):,.0f} "
        f"particle-steps/s, start-up and compilation included) -> {output}",
        file=sys.stderr,
    )
    limits = ", ".join(f"{k} {a[f'steps_limited_by_{k}']}" for k in LIMIT_NAMES)
    print(f"sphflow: steps governed by each time-step limit: {limits}; smallest dt {a['smallest_dt_s']:.3g} s "
          f"({a['smallest_dt_limit']})" + (f"; at rest from t = {a['stopped_at_rest_s']:.4g} s"
                                          if a["stopped_at_rest_s"] >= 0 else ""), file=sys.stderr)
    _report_application(ds, scenario)
    return 0


def _report_application(ds, scenario: Scenario) -> None:
    """The application scenes' own figures: run-out and front speed; melted fractions."""
    from sphflow.analysis import debris_front, melt_progress

    if scenario.name == "debris_flow":
        front = debris_front(ds)
        print(f"sphflow: run-out past the toe {front.attrs['final_runout_m']:.4g} m at t = {float(ds.time[-1]):.4g} s; "
              f"fastest front {front.attrs['largest_front_speed_m_s']:.3g} m/s", file=sys.stderr)
    elif (scenario.material.thermal is not None and scenario.material.thermal.model == "jump_ramp"
          and "temperature" in ds):
        m = melt_progress(ds)
        print(f"sphflow: above the liquidus {100 * float(m.above_liquidus[-1]):.0f} % of the mass; height "
              f"{float(m.height[0]):.4g} -> {float(m.height[-1]):.4g} m, spread {float(m.spread[0]):.4g} -> "
              f"{float(m.spread[-1]):.4g} m", file=sys.stderr)


def cmd_scenes(args) -> int:
    if args.name:
        if args.name not in scene_module.SCENES:
            print(f"error: unknown scene {args.name!r}; built-in: {', '.join(scene_module.SCENES)}", file=sys.stderr)
            return 2
        # the spec as the scene gives it, with its numerics resolved: what a run of it uses
        print(resolve(scene_module.SCENES[args.name]())[0].model_dump_json(indent=2))
        return 0
    for name, fn in scene_module.SCENES.items():
        doc = (inspect.getdoc(fn) or "").splitlines()[0]
        params = ", ".join(p for p in inspect.signature(fn).parameters if p != "kw")
        print(f"{name:12s} {doc}\n{'':12s} parameters: {params}")
    return 0


def cmd_compile(args) -> int:
    from sphflow import warmup
    from sphflow.engine._jit import CACHE_DIR

    names = [n.strip() for n in args.paths.split(",") if n.strip()] if args.paths else list(warmup.PATHS)
    unknown = [n for n in names if n not in warmup.PATHS]
    if unknown or not names:
        print(f"error: unknown path {', '.join(unknown) or '(none given)'}; the paths: {', '.join(warmup.PATHS)}",
              file=sys.stderr)
        return 2
    if args.list:
        plan = warmup.plan(names)
        for name in plan.names:
            print(f"{name:20s} {plan.state(name):30s} {warmup.PATHS[name].what}")
        return 0
    print(f"sphflow: compiling {len(names)} path{'s' if len(names) > 1 else ''} into {CACHE_DIR}", file=sys.stderr)
    t0 = time.perf_counter()
    results = warmup.warm_up(names, progress=True)
    compiled = [n for n, r in results.items() if r["compiled"]]
    print(f"sphflow: {len(results)} path{'s' if len(results) != 1 else ''} in {time.perf_counter() - t0:.1f} s: "
          f"{len(compiled)} compiled"
          f"{' (' + ', '.join(compiled) + ')' if compiled else ''}, {len(results) - len(compiled)} cached",
          file=sys.stderr)
    return 0


def _service_settings(args):
    from api.settings import Settings

    return Settings.from_env(runs_dir=args.runs_dir, workers=getattr(args, "workers", None),
                             dask_scheduler=getattr(args, "dask_scheduler", None), token=getattr(args, "token", None),
                             token_reads=getattr(args, "token_reads", None) or None,
                             warmup=getattr(args, "warmup", None))


def cmd_serve(args) -> int:
    from api.supervisor import serve

    settings = _service_settings(args)
    if settings.token_reads and settings.token is None:
        print("error: --token-reads needs a token (--token or SPHFLOW_TOKEN)", file=sys.stderr)
        return 2
    print(f"sphflow: serving on http://{args.host}:{args.port} (runs in {settings.runs_dir.resolve()}, "
          f"{'Dask at ' + settings.dask_scheduler if settings.dask_scheduler else f'{settings.workers} local workers'})",
          file=sys.stderr)
    serve(settings, args.host, args.port)
    return 0


def cmd_worker(args) -> int:
    import os

    from api.worker import spawn_workers, stop_workers, worker_loop

    settings = _service_settings(args)
    if args.count == 1:
        worker_loop(settings)
        return 0
    os.environ.setdefault("NUMBA_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // args.count)))
    processes = spawn_workers(settings, args.count)
    try:
        for p in processes:
            p.wait()
    except KeyboardInterrupt:
        pass
    finally:
        stop_workers(processes)
    return 0


def cmd_render(args) -> int:
    from sphflow.render import render

    out = Path(args.output) if args.output else Path(args.trajectory).with_suffix("")
    try:
        paths = render(args.trajectory, out, field=args.field, every=args.every, fps=args.fps, fmt=args.format)
    except (ValueError, RuntimeError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"sphflow: {len(paths['frames'])} frames, {paths['animation']}, {paths['diagnostics']}", file=sys.stderr)
    return 0


def cmd_export(args) -> int:
    from sphflow.export import export_vtk

    try:
        paths = export_vtk(args.trajectory, args.output, every=args.every)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"sphflow: {len(paths['frames'])} VTK files and {paths['index']} (open it in ParaView)", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sphflow", description="Viscoplastic SPH simulations.")
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="run a built-in scene or a JSON scenario spec")
    p_run.add_argument("target", metavar="SCENE_OR_SPEC.json")
    p_run.add_argument("-o", "--output", help="NetCDF trajectory to write (default runs/<name>-<time>.nc)")
    p_run.add_argument("--set", action="append", default=[], metavar="key=value",
                       help="override a parameter (output_fields takes a list of: " + ", ".join(OUTPUT_FIELDS) + ")")
    p_run.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p_run.set_defaults(func=cmd_run)
    p_sc = sub.add_parser("scenes", help="list built-in scenes, or print one's default spec")
    p_sc.add_argument("name", nargs="?")
    p_sc.set_defaults(func=cmd_scenes)
    p_comp = sub.add_parser("compile", help="compile ahead: fill the compiled cache for every path a run may take")
    p_comp.add_argument("--paths", help="comma-separated paths (default all; --list names them)")
    p_comp.add_argument("--list", action="store_true", help="list the paths, cached or not, with their expected "
                        "compile times, and compile nothing")
    p_comp.set_defaults(func=cmd_compile)
    p_render = sub.add_parser("render", help="frames, an animation and a diagnostics plot of a trajectory")
    p_render.add_argument("trajectory", metavar="RUN.nc")
    p_render.add_argument("-o", "--output", help="folder for the pictures (default: RUN/ beside the file)")
    p_render.add_argument("--field", default="speed", help="colour by: " + ", ".join(RENDER_FIELDS))
    p_render.add_argument("--every", type=int, default=1, help="draw every N-th frame")
    p_render.add_argument("--fps", type=float, default=10.0, help="animation frames per second")
    p_render.add_argument("--format", choices=("gif", "mp4"), default="gif", help="animation format (mp4 needs ffmpeg)")
    p_render.set_defaults(func=cmd_render)
    p_exp = sub.add_parser("export", help="a trajectory as files for other tools (--vtk: a ParaView time series)")
    p_exp.add_argument("trajectory", metavar="RUN.nc")
    p_exp.add_argument("--vtk", action="store_true", required=True,
                       help="one .vtu per frame (every field as point data) and a .pvd index with the frame times")
    p_exp.add_argument("-o", "--output", help="folder for the files (default: RUN-vtk/ beside the file)")
    p_exp.add_argument("--every", type=int, default=1, help="export every N-th frame")
    p_exp.set_defaults(func=cmd_export)
    p_serve = sub.add_parser("serve", help="the HTTP run service with local workers (or a Dask cluster)")
    p_serve.add_argument("--host", default="127.0.0.1")
    p_serve.add_argument("--port", type=int, default=8000)
    p_serve.add_argument("--runs-dir", help="run database and files (default runs/, or SPHFLOW_RUNS_DIR)")
    p_serve.add_argument("--workers", type=int, help="local worker processes (default 1, or SPHFLOW_WORKERS)")
    p_serve.add_argument("--dask-scheduler", help="send runs to this Dask scheduler instead (tcp://host:port)")
    p_serve.add_argument("--token", help="bearer token required for state-changing requests (or SPHFLOW_TOKEN)")
    p_serve.add_argument("--token-reads", action="store_true",
                         help="require the token on every read too, all but /health and the API docs "
                              "(or SPHFLOW_TOKEN_READS=1)")
    warmup_help = ("what each worker loads, or compiles on a cold cache, before its first run: the default "
                   "path, all paths (`sphflow compile`'s) or none (default: default, or SPHFLOW_WARMUP)")
    p_serve.add_argument("--warmup", choices=("default", "all", "none"), help=warmup_help)
    p_serve.set_defaults(func=cmd_serve)
    p_work = sub.add_parser("worker", help="worker processes alone, taking runs from the queue in --runs-dir")
    p_work.add_argument("--runs-dir", help="run database and files (default runs/, or SPHFLOW_RUNS_DIR)")
    p_work.add_argument("--count", type=int, default=1, help="worker processes to start")
    p_work.add_argument("--warmup", choices=("default", "all", "none"), help=warmup_help)
    p_work.set_defaults(func=cmd_worker)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
