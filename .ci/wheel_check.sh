#!/usr/bin/env bash
# What a user gets: builds the sdist and, from it, the wheel; checks the wheel
# holds every module of safevf_jax, envs and experiments; installs it in a fresh
# venv with constraints.txt; runs `safevf --help`, an unknown env and
# `safevf hovership --preset smoke` from an empty folder outside the repo (so
# nothing is imported from the source tree), and checks the run's results.json.
# `make wheel-check` runs it. KEEP=1 keeps the work folder; PYTHON picks the
# interpreter (python3).
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
python=${PYTHON:-python3}
work=$(mktemp -d "${TMPDIR:-/tmp}/safevf-wheel-check.XXXXXX")
if [[ "${KEEP:-0}" == 1 ]]; then
  echo "wheel-check: work folder $work"
else
  trap 'rm -rf "$work"' EXIT
fi
step() {
  echo "wheel-check: $1 ($((SECONDS - t0)) s)"
  t0=$SECONDS
}
t0=$SECONDS

# The build tools in a venv of their own; the user's venv gets only the wheel.
"$python" -m venv "$work/tools"
"$work/tools/bin/python" -m pip install --quiet --upgrade pip build
# sdist first, then the wheel from the unpacked sdist: no build/ in the repo,
# and a file the sdist leaves out is missing from the wheel too.
"$work/tools/bin/python" -m build --outdir "$work/dist" "$repo" >"$work/build.log" 2>&1 ||
  { cat "$work/build.log"; exit 1; }
wheel=$(ls "$work"/dist/safevf_jax-*.whl)
sdist=$(ls "$work"/dist/safevf_jax-*.tar.gz)
step "built $(basename "$sdist") and, from it, $(basename "$wheel")"

# Every module of the three packages is in the wheel, at the top level.
"$work/tools/bin/python" - "$wheel" "$repo" <<'EOF'
import sys
import zipfile
from pathlib import Path

wheel, repo = sys.argv[1], Path(sys.argv[2])
names = set(zipfile.ZipFile(wheel).namelist())
want = {
    p.relative_to(repo).as_posix()
    for pkg in ("safevf_jax", "envs", "experiments")
    for p in (repo / pkg).rglob("*.py")
    if "__pycache__" not in p.parts
}
missing = sorted(want - names)
if missing:
    sys.exit(f"wheel-check: the wheel lacks {missing}")
stray = sorted({n.split("/")[0] for n in names} - {"safevf_jax", "envs", "experiments"}
               - {n.split("/")[0] for n in names if ".dist-info/" in n})
if stray:
    sys.exit(f"wheel-check: the wheel has unexpected top-level entries {stray}")
entry = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
if "safevf = experiments.__main__:main" not in zipfile.ZipFile(wheel).read(entry).decode():
    sys.exit("wheel-check: the wheel has no safevf console script")
print(f"wheel-check: the wheel has all {len(want)} modules and the safevf script")
EOF

# A user's venv: the wheel, its dependencies at the tested versions.
"$python" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install --quiet --upgrade pip
"$work/venv/bin/python" -m pip install --quiet -c "$repo/constraints.txt" "$wheel"
step "installed the wheel in a fresh venv"

mkdir "$work/elsewhere"
cd "$work/elsewhere"
safevf="$work/venv/bin/safevf"
"$safevf" --help >/dev/null
"$safevf" --version
if "$safevf" nope 2>"$work/unknown.err"; then
  echo "wheel-check: safevf nope exited 0" >&2
  exit 1
fi
grep -q "unknown env 'nope'" "$work/unknown.err"
# The packages come from the venv, not from the repo.
"$work/venv/bin/python" - "$repo" <<'EOF'
import sys
from pathlib import Path

import envs
import experiments
import safevf_jax

for module in (safevf_jax, envs, experiments):
    if Path(sys.argv[1]) in Path(module.__file__).resolve().parents:
        sys.exit(f"wheel-check: {module.__name__} was imported from the repo: {module.__file__}")
EOF
step "safevf --help, --version and an unknown env"

"$safevf" hovership --preset smoke --out "$work/runs" --no-progress \
  >"$work/smoke.log" 2>&1 || { cat "$work/smoke.log"; exit 1; }
results=$(ls "$work"/runs/hovership-*/results.json)
"$work/venv/bin/python" - "$results" <<'EOF'
import json
import sys

results = json.load(open(sys.argv[1]))
missing = [k for k in ("lss", "tlss", "sacpa") if not results.get(k)]
if not results.get("complete") or missing:
    sys.exit(f"wheel-check: {sys.argv[1]} is incomplete (phases missing: {missing})")
EOF
step "safevf hovership --preset smoke wrote $(basename "$(dirname "$results")")/results.json"
echo "wheel-check: passed"
