#!/usr/bin/env bash
# Downloads the wheels an offline GPU machine (Python 3.12, JAX preinstalled) lacks.
# Usage: scripts/download_wheels.sh WHEELDIR     (run on a machine that reaches PyPI)
set -euo pipefail
dir=${1:?usage: scripts/download_wheels.sh WHEELDIR}
mkdir -p "$dir"
plat=(--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
      --platform manylinux2014_x86_64 --platform manylinux1_x86_64)
# Only what the project imports and the GPU image lacks (no viewer/rendering extras).
python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp "${plat[@]}" -d "$dir" \
  mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0 brax==0.14.2 gymnasium==1.4.0 farama-notifications==0.0.6 \
  tyro==1.0.17 docstring-parser==0.18.0 typeguard==4.7.0 tensorboardX==2.6.5 jaxopt==0.8.5 ml-collections==1.1.0 \
  trimesh==5.2.4 glfw==2.11.1 threadpoolctl==3.8.0
ls -la "$dir"
