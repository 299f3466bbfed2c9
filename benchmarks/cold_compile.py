"""Cold-cache wall time of README command 1's run, source trees side by side, alternating.

    python benchmarks/cold_compile.py TREE_A TREE_B [...] [--pairs 2] [--threads 1]
        [--args "run dam_break --set t_end=0.002"] [--markdown OUT.md]

Every measurement is a fresh ``python -m sphflow <args>`` with ``PYTHONPATH=TREE`` and
``NUMBA_CACHE_DIR`` a new empty folder (nothing compiled), timed from the process start to
its exit; the trees take turns (A, B, A, B, ...) so a change in the machine's load falls on
all of them. Reported: each try, the median per tree, and the ratio of each tree's median to
the first tree's. Each child's ``sphflow.__file__`` is checked to lie inside its tree.
"""

from __future__ import annotations

import argparse
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def cold_run(tree: Path, args: list[str], threads: int) -> float:
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, NUMBA_NUM_THREADS=str(threads), PYTHONPATH=str(tree))
        where = subprocess.run([sys.executable, "-c", "import sphflow; print(sphflow.__file__)"], env=env,
                               capture_output=True, text=True, check=True, cwd=out).stdout.strip()
        if not Path(where).resolve().is_relative_to(tree.resolve()):
            raise RuntimeError(f"{tree}: imported {where}")
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "sphflow", *args, "-o", str(Path(out) / "run.nc")], env=env,
                              capture_output=True, text=True, cwd=out)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{tree}: exit {proc.returncode}\n{proc.stderr[-2000:]}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("trees", type=Path, nargs="+")
    parser.add_argument("--pairs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--args", default="run dam_break --set t_end=0.002")
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    command = shlex.split(args.args)
    walls: dict[Path, list[float]] = {t: [] for t in args.trees}
    for k in range(args.pairs):
        for tree in args.trees:
            wall = cold_run(tree, command, args.threads)
            walls[tree].append(wall)
            print(f"round {k + 1}: {tree}: {wall:.1f} s", flush=True)
    first = statistics.median(walls[args.trees[0]])
    lines = [f"`sphflow {args.args}`, cold cache, {args.threads} thread(s), {args.pairs} alternating rounds", "",
             "| tree | tries (s) | median (s) | ratio to the first |", "|---|---|---|---|"]
    for tree, w in walls.items():
        med = statistics.median(w)
        lines.append(f"| {tree} | {', '.join(f'{x:.1f}' for x in w)} | {med:.1f} | {med / first:.2f} |")
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")


if __name__ == "__main__":
    main()
