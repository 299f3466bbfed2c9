#!/usr/bin/env bash
# Install the peer SPH codes (PySPH, SPlisHSPlasH) into their own venv,
# benchmarks/peers/.venv. They are never dependencies of sphflow.
#   bash benchmarks/peers/setup.sh
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
py="${PYTHON:-python3}"
t0=$(date +%s)
[ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
pip="$venv/bin/python -m pip"
$pip install -q --upgrade pip setuptools wheel
# PySPH 1.0b2 is an sdist: it compiles Cython extensions (needs gcc and the Python
# headers) and its run-time code generation needs mako, cyarray and compyle.
$pip install -q "numpy<2" "cython<3.1" mako cyarray compyle pytools
$pip install -q --no-build-isolation pysph
# SPlisHSPlasH: a binary wheel (the `splash` command).
$pip install -q pysplishsplash
$venv/bin/python - <<'PY'
import importlib.metadata as md
for p in ("pysph", "pysplishsplash", "numpy", "cython", "compyle", "cyarray"):
    print(f"{p} {md.version(p)}")
PY
echo "peers installed in $venv in $(( $(date +%s) - t0 )) s"
