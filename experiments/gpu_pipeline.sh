# Shared by the unattended GPU pipelines (gpu_penalty_fix.sh, gpu_peers.sh), sourced with the
# pipeline's arguments: `. "$(dirname "$0")/gpu_pipeline.sh" NAME "$@"` (NAME: the script's
# name for its usage line). Reads OUT_DIR and BUDGET_S; sets DIR, BUDGET, LOG (OUT_DIR/logs),
# R (OUT_DIR/results, with R/cells), T0, `left` (seconds of the budget left) and `stage`
# (a timestamped line in LOG/stages.txt); copies the repository to OUT_DIR/repo and works
# there, so the run is independent of later edits; turns off JAX's GPU memory preallocation
# (several processes share the GPU). MODEL_CACHE_IN=<folder> (e.g. a copy of another machine's
# ~/.cache/mboil_jax/datasets/models): its fitted models and fit snapshots are copied into this
# host's model cache first (existing ones kept), so the cells load those fits, or resume the
# snapshots, instead of fitting from scratch; each record's fit_segments says where which
# epochs ran.
DIR=${2:?usage: $1 OUT_DIR BUDGET_S}
BUDGET=${3:?usage: $1 OUT_DIR BUDGET_S}
if [ -n "${MODEL_CACHE_IN:-}" ]; then
  [ -d "$MODEL_CACHE_IN" ] || { echo "$1: MODEL_CACHE_IN=$MODEL_CACHE_IN is not a folder" >&2; exit 2; }
  MODELS="${MBOIL_CACHE:-$HOME/.cache/mboil_jax}/datasets/models"; mkdir -p "$MODELS"
  cp -rn "$MODEL_CACHE_IN"/. "$MODELS"/ || exit 2
fi
T0=$(date +%s)
left() { echo $(( BUDGET - ($(date +%s) - T0) )); }
stage() { echo "$(( $(date +%s) - T0 )) s: $*" | tee -a "$LOG/stages.txt"; }
LOG=$DIR/logs; R=$DIR/results
mkdir -p "$LOG" "$R/cells"; : > "$LOG/stages.txt"
rm -rf "$DIR/repo"; cp -r "$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)" "$DIR/repo"; cd "$DIR/repo" || exit 2
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
# cpu_data ENV KIND [ARGS...]: build (or find cached) a dataset on the host's CPU, one thread
# outside the policies' products (which generate.py runs on its BLAS_THREADS, 2, whatever the
# process's settings: the arrays depend on that count), so that several builds share the cores
cpu_data() { OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 JAX_PLATFORMS=cpu \
             python3 -m mboil_jax.data make --env "$1" --kind "$2" "${@:3}"; }
