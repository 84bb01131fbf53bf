#!/usr/bin/env bash
# Fetches into DIR (default .whl) the Python 3.12 x86-64 wheels that a GPU
# image with jax, flax, optax, orbax-checkpoint, chex, matplotlib, tqdm and
# scipy lacks for this project: brax, mujoco and what they need at import.
# Run it where PyPI is reachable; scripts/gpu_check.sh installs them offline.
set -euo pipefail
dir=${1:-.whl}
python=${PYTHON:-python3}
platforms=()
for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64 \
  manylinux1_x86_64; do
  platforms+=(--platform "$p")
done
"$python" -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  "${platforms[@]}" -d "$dir" \
  brax==0.14.2 mujoco==4.0.1 mujoco-core==4.0.1 mujoco-studio==4.0.1 mujoco-mjx==3.17.0 \
  jaxopt==0.8.5 ml-collections==1.1.0 tensorboardX==2.6.5 trimesh==5.2.4 glfw==2.11.1 \
  pyopengl==3.1.10
