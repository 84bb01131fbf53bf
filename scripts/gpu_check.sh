#!/usr/bin/env bash
# The GPU check, sized for 15 minutes of one GPU.
#
#   scripts/gpu_check.sh OUT_DIR [WHEELS_DIR]
#
# For a GPU image that has jax with its CUDA plugin, flax, optax,
# orbax-checkpoint, chex, matplotlib, tqdm and scipy, but not brax or mujoco.
# It installs the wheels in WHEELS_DIR (default .whl; docs/performance.md says
# how to fetch them) and the project without its dependencies, then runs
#   1. the benchmark, with a jax.profiler trace of the update;
#   2. the 50-seed hovership study;
#   3. a 1,000-seed LSS;
# and leaves six files in OUT_DIR: gpu_check.log (everything printed),
# bench.json, results50.json, results1000.json, trace.tgz, and
# gpu_check.json with the wall times side by side.
set -euo pipefail
out=${1:?usage: scripts/gpu_check.sh OUT_DIR [WHEELS_DIR]}
wheels=${2:-.whl}
cd "$(dirname "$0")/.."
mkdir -p "$out"
out=$(cd "$out" && pwd)
log="$out/gpu_check.log"
work=$(mktemp -d)
export PYTHONUNBUFFERED=1

site="$work/site"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
  --target "$site" "$wheels"/*.whl 2>&1 | tee -a "$log"
# The project itself without its dependencies; the image may lack a setuptools
# that builds it offline, and then the checkout on the path stands in for it.
python3 -m pip install -q --no-index --no-deps --no-build-isolation --target "$site" . \
  >>"$log" 2>&1 || echo "project not installed; running from the checkout" | tee -a "$log"
export PYTHONPATH="$site:$PWD"
python3 -c "import jax; print('jax', jax.__version__, jax.devices())" 2>&1 | tee -a "$log"

python3 -m experiments.bench --seeds 50 1000 10000 --trace "$work/trace" \
  --out "$out/bench.json" 2>&1 | tee -a "$log"
tar czf "$out/trace.tgz" -C "$work" trace
python3 -m experiments.hovership --seeds 50 --no-progress --out "$work/runs50" 2>&1 | tee -a "$log"
python3 -m experiments.hovership --phase lss --seeds 1000 --no-progress --no-tensorboard \
  --out "$work/runs1000" 2>&1 | tee -a "$log"
cp "$work"/runs50/*/results.json "$out/results50.json"
cp "$work"/runs1000/*/results.json "$out/results1000.json"

python3 - "$out" <<'PY' 2>&1 | tee -a "$log"
import json, sys
out = sys.argv[1]
summary = {}
for n in ("50", "1000"):
    results = json.load(open(f"{out}/results{n}.json"))
    summary[f"{n}_seeds"] = {"wall_time_s": results["wall_time_s"], "devices": results["devices"]}
walls = {n: summary[f"{n}_seeds"]["wall_time_s"] for n in ("50", "1000")}
summary["lss_1000_over_50_seeds_time"] = walls["1000"]["lss"] / walls["50"]["lss"]
summary["study_50_seeds_min"] = walls["50"]["total"] / 60
json.dump(summary, open(f"{out}/gpu_check.json", "w"), indent=2)
print(json.dumps(summary, indent=2))
PY
rm -rf "$work"
