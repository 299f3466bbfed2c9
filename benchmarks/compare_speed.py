"""Speed of two source trees of sphflow, measured in alternating fresh processes.

    python benchmarks/compare_speed.py --old TREE_A --new TREE_B [--pairs 3]
        [--scenes dam_break_2d,slump_3d] [--compile-pairs 2] [--threads N] [--quick]
        [--markdown OUT.md]

TREE_A and TREE_B are checkouts holding ``sphflow/`` (e.g. ``git worktree add /tmp/old
<commit>``). Every measurement is a fresh process with ``PYTHONPATH=TREE``, run old, new,
old, new, ... so machine noise falls on both alike; each child prints the
``sphflow.__file__`` it imported and the run stops if it is not inside its tree.

* Stepping (``--pairs`` per scene): build ``Simulation(scenario)``, ``advance`` a few
  steps as warm-up (this also loads or compiles the code), then time a fixed number of
  steps through repeated ``sim.advance(T_BIG, k)``; reported are particle-steps per
  second (``sim.state.n`` times steps over wall time), their median per tree, and the
  ratio new/old of the medians with its min/max over the pairs.
* Cold compilation (``--compile-pairs``): a fresh process with ``NUMBA_CACHE_DIR`` a new
  empty folder, timed from before ``import sphflow`` (numba's import included) to the end
  of the first ``advance`` of a small 2D dam break.

Scenes: ``dam_break_2d`` (dx = a/40, 4,778 particles), ``slump_3d`` (a 3D cylinder slump,
dx = H/12, 16,896 particles); ``--quick`` uses small versions and few steps, to try the
script out. Only the interface both trees keep is used: ``Simulation(scenario)``,
``.advance(t_target, max_chunk)`` returning ``(status, row)``, ``.state.n``, ``.steps``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

T_BIG = 1e9  # a target time never reached: every advance stops at its step count
A = 0.05715  # dam-break column width (Martin & Moyce)

# name: (full scene, quick scene, timed steps full, timed steps quick); built in the child
SCENES = {
    "dam_break_2d": (lambda sc: sc.dam_break(dx=A / 40), lambda sc: sc.dam_break(dx=A / 16), 2000, 300),
    "slump_3d": (lambda sc: sc.slump(dim=3, dx=0.1 / 12), lambda sc: sc.slump(dim=3, dx=0.1 / 6), 300, 50),
}
COMPILE_SCENE = "dam_break_2d"  # its quick version
WARMUP = 10


def _steps(sim, n: int) -> None:
    done = 0
    while done < n:
        before = sim.steps
        status, row = sim.advance(T_BIG, n - done)
        if sim.steps == before or status not in (0, 1):  # 0 reached target, 1 chunk done
            raise RuntimeError(f"advance stopped with status {status} (row {row}) after {sim.steps} steps")
        done += sim.steps - before


def child(spec: dict) -> None:
    """One measurement, in a fresh process: prints one JSON line."""
    t0 = time.perf_counter()
    import numba

    import sphflow
    from sphflow import scenes
    from sphflow.runner import Simulation

    t_import = time.perf_counter()
    full, quick = SCENES[spec["scene"]][:2]
    sim = Simulation((quick if spec["quick"] else full)(scenes))
    _steps(sim, spec["warmup"])
    t_first = time.perf_counter()
    out = {"sphflow_file": sphflow.__file__, "particles": sim.state.n, "threads": numba.get_num_threads(),
           "import_s": t_import - t0, "to_first_advance_s": t_first - t0}
    if spec["steps"]:
        before = sim.steps
        tick = time.perf_counter()
        _steps(sim, spec["steps"])
        wall = time.perf_counter() - tick
        steps = sim.steps - before
        out.update(steps=steps, wall=wall, particle_steps_per_s=sim.state.n * steps / wall)
    print(json.dumps(out))


def spawn(tree: Path, spec: dict, env: dict | None = None) -> dict:
    """Run :func:`child` with ``PYTHONPATH=tree`` and check that it imported that tree."""
    env = {**os.environ, "PYTHONPATH": str(tree), **(env or {})}
    with tempfile.TemporaryDirectory() as cwd:  # nothing importable in the working folder
        p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)],
                           env=env, cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"child for {tree} failed:\n{p.stderr}")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    if not Path(os.path.abspath(out["sphflow_file"])).is_relative_to(tree):
        sys.exit(f"child for {tree} imported {out['sphflow_file']} instead")
    return out


def _ratio_cells(old: list[float], new: list[float]) -> str:
    """Markdown cells: the ratio new/old of the medians, and its min and max over the pairs."""
    pairs = [n / o for o, n in zip(old, new)]
    return f"{statistics.median(new) / statistics.median(old):.3f} | {min(pairs):.3f} | {max(pairs):.3f} |"


def _revision(tree: Path) -> str:
    try:
        rev = subprocess.run(["git", "-C", str(tree), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, check=True).stdout.strip()
        return f"{tree} ({rev})"
    except (OSError, subprocess.CalledProcessError):
        return str(tree)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--old", type=Path)
    ap.add_argument("--new", type=Path)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--compile-pairs", type=int, default=2)
    ap.add_argument("--scenes", default="dam_break_2d,slump_3d")
    ap.add_argument("--steps", type=int, help="timed steps per process (default: per scene)")
    ap.add_argument("--threads", type=int, help="NUMBA_NUM_THREADS of the children (default: inherited)")
    ap.add_argument("--quick", action="store_true", help="small scenes, few steps: to try the script")
    ap.add_argument("--markdown", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    if args.child:
        return child(json.loads(args.child))
    if args.old is None or args.new is None:
        ap.error("--old and --new are required")
    trees = {side: Path(os.path.abspath(t)) for side, t in (("old", args.old), ("new", args.new))}
    for tree in trees.values():
        if not (tree / "sphflow" / "__init__.py").is_file():
            ap.error(f"{tree} holds no sphflow/__init__.py")
    names = [s for s in args.scenes.split(",") if s]
    if unknown := set(names) - set(SCENES):
        ap.error(f"unknown scenes {sorted(unknown)}; known: {sorted(SCENES)}")
    env = {"NUMBA_NUM_THREADS": str(args.threads)} if args.threads else {}

    rates = {s: {"old": [], "new": []} for s in names}
    info = {}
    for pair in range(args.pairs):
        for scene in names:
            steps = args.steps or SCENES[scene][3 if args.quick else 2]
            for side in ("old", "new"):
                out = spawn(trees[side], {"scene": scene, "quick": args.quick, "warmup": WARMUP, "steps": steps}, env)
                rates[scene][side].append(out["particle_steps_per_s"])
                info.setdefault((scene, side), out)
                print(f"pair {pair + 1} {scene} {side}: {out['particles']} particles, {out['steps']} steps, "
                      f"{out['wall']:.2f} s, {out['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s", flush=True)
    compile_s, compile_threads = {"old": [], "new": []}, []
    for pair in range(args.compile_pairs):
        for side in ("old", "new"):
            with tempfile.TemporaryDirectory() as cache:
                out = spawn(trees[side], {"scene": COMPILE_SCENE, "quick": True, "warmup": 5, "steps": 0},
                            {**env, "NUMBA_CACHE_DIR": cache})
                if not any(Path(cache).rglob("*.nbi")):  # it compiled, but did it cache there (and load none)?
                    print(f"warning: {side} wrote no cache into NUMBA_CACHE_DIR; was its compile cold?")
            compile_s[side].append(out["to_first_advance_s"])
            compile_threads.append(out["threads"])
            print(f"compile pair {pair + 1} {side}: {out['to_first_advance_s']:.1f} s "
                  f"(import {out['import_s']:.1f} s)", flush=True)

    threads = sorted({o["threads"] for o in info.values()} | set(compile_threads))
    lines = [f"old: {_revision(trees['old'])}", f"new: {_revision(trees['new'])}",
             f"{os.cpu_count()} CPUs, numba threads {threads}, {args.pairs} pairs{' (quick)' if args.quick else ''}",
             "",
             "| scene | particles | steps | old M particle-steps/s | new M particle-steps/s | new/old | min | max |",
             "|---|---|---|---|---|---|---|---|"]
    for scene in names if args.pairs > 0 else []:
        o, n = rates[scene]["old"], rates[scene]["new"]
        po, pn = info[(scene, "old")]["particles"], info[(scene, "new")]["particles"]
        if po != pn:
            print(f"warning: {scene} has {po} particles in old, {pn} in new")
        lines.append(f"| {scene} | {po if po == pn else f'{po}/{pn}'} | {info[(scene, 'old')]['steps']} | "
                     f"{statistics.median(o) / 1e6:.3f} | {statistics.median(n) / 1e6:.3f} | " + _ratio_cells(o, n))
    if args.compile_pairs:
        o, n = compile_s["old"], compile_s["new"]
        lines += ["", "| cold compile, import to first advance | old s | new s | new/old | min | max |",
                  "|---|---|---|---|---|---|",
                  f"| {COMPILE_SCENE} (quick size), {args.compile_pairs} pairs | {statistics.median(o):.1f} | "
                  f"{statistics.median(n):.1f} | " + _ratio_cells(o, n)]
    print("\n" + "\n".join(lines))
    if args.markdown:
        args.markdown.write_text("# Speed: old against new\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
