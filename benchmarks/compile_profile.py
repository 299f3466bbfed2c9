"""Where cold compilation goes: numba's compile events per compiled function, for four runs.

    python benchmarks/compile_profile.py [--cases dam_break,implicit_slump,isph_dam_break,heat_3d]
        [--tree TREE] [--markdown OUT.md] [--json OUT.json] [--top 25]

Every case runs in a fresh process (``PYTHONPATH=TREE``, default this checkout) with
``NUMBA_CACHE_DIR`` a new empty folder and one thread, under numba's compile-event recorder
(``numba.core.event.install_recorder("numba:compile")``). A compile event spans one
function's typing and lowering for one signature, and nests the compiles of the callees it
needs; so each function gets its *inclusive* time (the event's span) and its *self* time (the
span less its direct children's), summed over its signatures, with the number of signatures.
Also reported per case: the wall time from before ``import sphflow`` to the end of the run, and
the sum of the top-level events (the compile a user waits for).

Cases (short runs: the compile, not the stepping, is what is measured):

* ``dam_break``: README command 1's scene, ``t_end = 0.002``, its defaults (explicit WCSPH);
* ``implicit_slump``: a J = 1e4 Mendes-Dutra slump (auto picks the implicit viscous step);
* ``isph_dam_break``: the dam break with ``numerics.pressure = {"solver": "isph"}``;
* ``heat_3d``: the 3D melting box at ``dx = size / 6`` (heat, temperature-dependent law).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "dam_break": "from_scene('dam_break', {'t_end': 0.002})",
    "implicit_slump": ("from_scene('slump', {'dx': 0.01, 't_end': 0.002, 'rheology': {'model': 'mendes_dutra', "
                       "'J': 1e4, 'n': 0.5, 'tau0': 98.1, 'K': 10.0}})"),
    "isph_dam_break": "from_scene('dam_break', {'t_end': 0.002, 'numerics.pressure': {'solver': 'isph'}})",
    "heat_3d": "from_scene('melting', {'dim': 3, 'dx': 0.1 / 6, 't_end': 0.002})",
}

CHILD = textwrap.dedent("""
    import json, sys, time
    t0 = time.perf_counter()
    from numba.core import event
    with event.install_recorder("numba:compile") as rec:
        import sphflow
        from sphflow.overrides import from_scene
        from sphflow.runner import run
        scenario = {scenario}
        run(scenario, output={output!r})
    wall = time.perf_counter() - t0
    spans, stack = [], []
    for ts, ev in rec.buffer:
        if ev.is_start:
            stack.append([ts, ev.data["dispatcher"], str(ev.data["args"]), 0.0])
        else:
            start, disp, args, children = stack.pop()
            span = ts - start
            if stack:
                stack[-1][3] += span
            name = getattr(disp, "__qualname__", None) or getattr(disp.py_func, "__qualname__", str(disp))
            module = getattr(disp.py_func, "__module__", "")
            spans.append(dict(name=name, module=module, args=args, inclusive=span, self=span - children,
                              top=not stack))
    print("PROFILE " + json.dumps(dict(wall=wall, file=sphflow.__file__, spans=spans)))
""")


def profile(case: str, tree: Path) -> dict:
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, NUMBA_NUM_THREADS="1", PYTHONPATH=str(tree))
        code = CHILD.format(scenario=CASES[case], output=str(Path(out) / "run.nc"))
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=out)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("PROFILE ")), None)
    if proc.returncode != 0 or line is None:
        raise RuntimeError(f"{case} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    result = json.loads(line[len("PROFILE "):])
    if not Path(result["file"]).resolve().is_relative_to(tree.resolve()):
        raise RuntimeError(f"{case} imported {result['file']}, outside {tree}")
    return result


def by_function(spans: list[dict]) -> list[dict]:
    table: dict[str, dict] = {}
    for s in spans:
        row = table.setdefault(s["name"], dict(name=s["name"], module=s["module"], signatures=0, self=0.0,
                                               inclusive=0.0))
        row["signatures"] += 1
        row["self"] += s["self"]
        row["inclusive"] += s["inclusive"]
    return sorted(table.values(), key=lambda r: -r["self"])


def markdown(results: dict[str, dict], top: int) -> str:
    lines = []
    for case, res in results.items():
        rows = by_function(res["spans"])
        compiled = sum(s["inclusive"] for s in res["spans"] if s["top"])
        lines += [f"### {case}", "",
                  f"Wall from before `import sphflow` to the run's end: {res['wall']:.1f} s; "
                  f"compile (top-level events): {compiled:.1f} s; {len(res['spans'])} compile events, "
                  f"{len(rows)} functions.", "",
                  "| function | module | signatures | self s | inclusive s |", "|---|---|---|---|---|"]
        for r in rows[:top]:
            lines.append(f"| `{r['name']}` | {r['module'].removeprefix('sphflow.engine.')} | {r['signatures']} | "
                         f"{r['self']:.2f} | {r['inclusive']:.2f} |")
        rest = rows[top:]
        if rest:
            lines.append(f"| {len(rest)} others | | {sum(r['signatures'] for r in rest)} | "
                         f"{sum(r['self'] for r in rest):.2f} | |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--tree", type=Path, default=ROOT)
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()
    results = {}
    for case in args.cases.split(","):
        results[case] = profile(case, args.tree)
        compiled = sum(s["inclusive"] for s in results[case]["spans"] if s["top"])
        print(f"{case}: wall {results[case]['wall']:.1f} s, compile {compiled:.1f} s", flush=True)
    text = markdown(results, args.top)
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    if args.json:
        args.json.write_text(json.dumps(results))


if __name__ == "__main__":
    main()
