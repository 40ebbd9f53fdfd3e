#!/usr/bin/env bash
# Installs mboil_jax and its missing dependencies from a local wheel folder on an offline
# machine that already has JAX (the GPU image). Packages already importable are skipped.
# Usage: scripts/offline_install.sh WHEELDIR [TARGET]
#   TARGET: optional folder for `pip install --target` (then add it to PYTHONPATH);
#           default: the current environment.
#   OFFLINE_OPTIONAL="DIST ...": distributions that may be absent from WHEELDIR (skipped with a
#           line saying so instead of failing), e.g. "mujoco-mjx brax jaxopt ml-collections trimesh"
#           for a job that never steps MJX: Algorithm 2, BC and the offline baselines evaluate in
#           C MuJoCo; Adversarial IL and the MJX conformance tests need them.
set -euo pipefail
dir=${1:?usage: scripts/offline_install.sh WHEELDIR [TARGET]}
target=${2:-}
[ -d "$dir" ] || { echo "offline_install: wheel folder '$dir' does not exist" >&2; exit 2; }
here=$(cd "$(dirname "$0")/.." && pwd)
# distribution name -> import name
pkgs=(mujoco-core:mujoco._structs mujoco:mujoco mujoco-mjx:mujoco.mjx brax:brax gymnasium:gymnasium
      farama-notifications:farama_notifications tyro:tyro docstring-parser:docstring_parser typeguard:typeguard
      tensorboardX:tensorboardX jaxopt:jaxopt ml-collections:ml_collections trimesh:trimesh
      flax:flax optax:optax chex:chex orbax-checkpoint:orbax.checkpoint tqdm:tqdm matplotlib:matplotlib h5py:h5py
      glfw:glfw)
wheels=()
for entry in "${pkgs[@]}"; do
  dist=${entry%%:*}; mod=${entry#*:}
  if python3 -c "import $mod" >/dev/null 2>&1; then echo "present: $dist"; continue; fi
  norm=$(echo "$dist" | tr '-' '_'); lower=$(echo "$norm" | tr 'A-Z' 'a-z')
  w=$(ls "$dir"/${norm}-*.whl "$dir"/${lower}-*.whl "$dir"/${dist}-*.whl 2>/dev/null | head -n 1 || true)
  if [ -z "$w" ]; then
    case " ${OFFLINE_OPTIONAL:-} " in
      *" $dist "*) echo "skipped (optional, no wheel in $dir): $dist"; continue;;
    esac
    echo "offline_install: no wheel for missing package '$dist' in $dir" >&2; exit 2
  fi
  wheels+=("$w")
done
args=(-q --no-index --no-deps --no-compile --no-cache-dir)
[ -n "$target" ] && args+=(--target "$target")
if [ ${#wheels[@]} -gt 0 ]; then python3 -m pip install "${args[@]}" "${wheels[@]}"; fi
if [ -n "$target" ]; then
  ln -sfn "$here/mboil_jax" "$target/mboil_jax"
  echo "installed into $target: export PYTHONPATH=$target:\$PYTHONPATH"
else
  python3 -m pip install "${args[@]}" --no-build-isolation -e "$here"
fi
