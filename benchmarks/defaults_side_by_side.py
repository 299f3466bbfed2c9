"""Every case of the cost-against-error table at the defaults, two source trees side by side in one
invocation (each row of one tree right after the same row of the other: the machine's drift is
shared), one thread.

    python benchmarks/defaults_side_by_side.py --before /path/to/old/checkout [--cases dam_break slump]

Each row runs in a fresh process with the tree on ``PYTHONPATH`` (its own compiled cache, warmed by
a short run first, as ``benchmarks/cost_error.py`` does); the error measures are cost_error.py's
(of the tree under test). Writes ``benchmarks/results/defaults_side_by_side.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "results" / "defaults_side_by_side.md"

ROW = """
import json, sys
sys.path.insert(0, {bench!r})
import cost_error as ce
builder, _, res_full, _, _ = ce.CASES[{case!r}]
row = ce.measure({case!r}, builder, {n}, False, ce.KERNELS[0], {{}}, failures=True)
try:
    import sphflow, json as j
    s, _ = builder({n}, False)
    from sphflow.numerics import resolve
    num = resolve(s)[0].numerics
    row["method"] = f"{{num.viscosity_solver}} / {{num.pressure_solver}}"
except ImportError:
    row["method"] = "explicit / wcsph"
print("ROW " + json.dumps(row))
"""


def run_row(tree: Path, case: str, n: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "NUMBA_NUM_THREADS": "1"}
    code = ROW.format(bench=str(tree / "benchmarks"), case=case, n=n)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tree)
    for line in out.stdout.splitlines():
        if line.startswith("ROW "):
            return json.loads(line[4:])
    return {"case": case, "resolution": n, "failed": out.stderr[-500:]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", type=Path, required=True, help="the other checkout (its sphflow and benchmarks/)")
    ap.add_argument("--cases", nargs="*", default=None)
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    import cost_error as ce

    after = HERE.parent
    lines = ["# The cost-against-error cases at the defaults, two trees side by side (one invocation, one thread)",
             "", f"before: {args.before}; after: {after}", "",
             "| case | resolution | method before | method after | error before | error after | change | "
             "wall before [s] | wall after [s] | after / before |", "|---|---|---|---|---|---|---|---|---|---|"]
    for case in args.cases or list(ce.CASES):
        for n in ce.CASES[case][2]:
            b = run_row(args.before, case, n)
            a = run_row(after, case, n)
            print(json.dumps({"before": b, "after": a}), flush=True)
            if b.get("failed") or a.get("failed"):
                lines.append(f"| {case} | {n} | failed: {b.get('failed', '')[:80]} {a.get('failed', '')[:80]} |")
                continue
            change = a["error"] / b["error"] - 1 if b["error"] else float("nan")
            lines.append(f"| {case} | {n} | {b['method']} | {a['method']} | {b['error']:.4g} | {a['error']:.4g} | "
                         f"{100 * change:+.1f} % | {b['wall_s']:.3g} | {a['wall_s']:.3g} | "
                         f"{a['wall_s'] / b['wall_s']:.2f} |")
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
