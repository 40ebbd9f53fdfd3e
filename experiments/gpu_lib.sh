# Shared by the gpu_*_set.sh scripts, sourced from the repository root with the script's
# arguments: `. experiments/gpu_lib.sh "$@"`. Sets LOG (default /tmp/core, created) and
# TA (the extra train flags, the first argument), and turns off JAX's GPU memory
# preallocation (several processes share the GPU).
LOG=${LOG:-/tmp/core}
mkdir -p "$LOG"
TA=${1:-}
export XLA_PYTHON_CLIENT_PREALLOCATE=false
# data ENV KIND: build (or find cached) a dataset on the CPU, the same bits as the other
# cells' data; its JSON line (path, content checksum, wall time) goes to $LOG/data_ENV_KIND.log
data() { JAX_PLATFORMS=cpu python3 -m mboil_jax.data make --env "$1" --kind "$2" >> "$LOG/data_$1_$2.log" 2>&1; }
# xa SCRIPT ARGS...: one experiment script with the shared train flags, then its exit status
xa() { python3 "experiments/$1.py" --train-args "$TA" "${@:2}"; echo "$* : exit $?"; }
