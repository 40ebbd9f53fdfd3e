# Shared by the unattended GPU pipelines (gpu_penalty_fix.sh, gpu_peers.sh), sourced with the
# pipeline's arguments: `. "$(dirname "$0")/gpu_pipeline.sh" NAME "$@"` (NAME: the script's
# name for its usage line). Reads OUT_DIR and BUDGET_S; sets DIR, BUDGET, LOG (OUT_DIR/logs),
# R (OUT_DIR/results, with R/cells), T0, `left` (seconds of the budget left) and `stage`
# (a timestamped line in LOG/stages.txt); copies the repository to OUT_DIR/repo and works
# there, so the run is independent of later edits; turns off JAX's GPU memory preallocation
# (several processes share the GPU). CACHE_IN=<folder> laid out like the cache
# (~/.cache/mboil_jax: datasets/*.npz with their .json, datasets/models/): its datasets,
# fitted models and fit snapshots are copied into this host's cache first (existing ones
# kept; experiments/cache_in.sh, safe with several pipelines starting at once). Datasets built on CPUs with other BLAS kernels differ in their last bits (the H100
# and H200 hosts' do), so a re-run meant to pair with a recorded cell brings that cell's
# datasets; cached fits are loaded, snapshots resumed, and each record's fit_segments says
# where which epochs ran. CACHE_OUT=1 has experiments/gpu_pack.sh also bring this host's fits of
# whole datasets (experiments/cache_pack.py: the shared fits, not the fine-tunes) as
# cache_models.tgz.partNN; gpu_unpack.sh puts them into runs/cache_in, for CACHE_IN=runs/cache_in
# on the next machine.
DIR=${2:?usage: $1 OUT_DIR BUDGET_S}
BUDGET=${3:?usage: $1 OUT_DIR BUDGET_S}
if [ -n "${CACHE_IN:-}" ]; then
  [ -d "$CACHE_IN" ] || { echo "$1: CACHE_IN=$CACHE_IN is not a folder" >&2; exit 2; }
  bash "$(dirname "${BASH_SOURCE[0]}")/cache_in.sh" "$CACHE_IN" "${MBOIL_CACHE:-$HOME/.cache/mboil_jax}" || exit 2
fi
T0=$(date +%s)
left() { echo $(( BUDGET - ($(date +%s) - T0) )); }
stage() { echo "$(( $(date +%s) - T0 )) s: $*" | tee -a "$LOG/stages.txt"; }
LOG=$DIR/logs; R=$DIR/results
mkdir -p "$LOG" "$R/cells"; : > "$LOG/stages.txt"
rm -f "$DIR/cache_out"; [ -n "${CACHE_OUT:-}" ] && echo "${MBOIL_CACHE:-$HOME/.cache/mboil_jax}" > "$DIR/cache_out"
rm -rf "$DIR/repo"; cp -r "$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)" "$DIR/repo"; cd "$DIR/repo" || exit 2
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
# cpu_data ENV KIND [ARGS...]: build (or find cached) a dataset on the host's CPU, one thread
# outside the policies' products (which generate.py runs on its BLAS_THREADS for the generator,
# whatever the process's settings) and the MuJoCo stepping threads, so that several builds share the cores
cpu_data() { OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 JAX_PLATFORMS=cpu \
             python3 -m mboil_jax.data make --env "$1" --kind "$2" "${@:3}"; }
# task_datasets "ENVS" SPEC...: every task's datasets with cpu_data, the tasks in parallel (a SPEC is
# cpu_data's arguments after the task, e.g. "w --size 56000 --seed 1"; "none" is skipped), each
# task's output in LOG/data_ENV.log, between two stage lines
task_datasets() {
  local envs=$1 e spec; shift
  stage "datasets (budget ${BUDGET} s)"
  for e in $envs; do
    # shellcheck disable=SC2086  # a SPEC is a word list
    ( for spec in "$@"; do [ "$spec" = none ] || cpu_data "$e" $spec; done ) > "$LOG/data_$e.log" 2>&1 &
  done
  wait
  stage "datasets built"
}
# the dataset generator's bits on this host against the 2-core CPU's (tests/test_data.py pins
# them): one line in stages.txt, built beside the pipeline's first stage
( sha=$(cpu_data hopper expert_det --data-dir "$DIR/generator_check" 2>/dev/null | sed -n 's/.*"sha256": "\([0-9a-f]*\)".*/\1/p')
  case "$sha" in 167ce4b9b7b1*) same="the same bits";; "") same="build failed";; *) same="OTHER bits";; esac
  stage "generator check: hopper expert_det ${sha:0:12} on this host, 167ce4b9b7b1 on the 2-core CPU: $same" ) &
# advil_arms "ENVS" EPOCHS RUN_S: Adversarial IL with 1000 and with 5000 rollouts per epoch on each task
# (w data, 3 sampled expert trajectories, tuning seeds 10-12, the paper preset for EPOCHS epochs), one
# process per task and count, side by side, each stopped after RUN_S seconds at its last checkpoint
# (--resume: a directory brought by ADVIL_RESUME_IN, gpu_pack.sh's resume_advil_rollouts.tgz joined by
# gpu_unpack.sh, continues from its checkpoint); then the unfinished ones, newest checkpoint only, go
# to DIR/resume/advil_rollouts.tgz (experiments/resume_pack.py --unfinished) for gpu_pack.sh, and
# the finished ones' summaries to R/advil_rollouts.{json,md} (experiments/summarise_runs.py).
# Sets ADVIL_DONE (the number of finished runs).
advil_arms() {
  local envs=$1 epochs=$2 run_s=$3 e r dirs packed
  if [ -n "${ADVIL_RESUME_IN:-}" ]; then
    mkdir -p runs/advil_rollouts && tar xzf "$ADVIL_RESUME_IN" -C runs/advil_rollouts \
      || { stage "advil: ADVIL_RESUME_IN=$ADVIL_RESUME_IN is not a readable archive"; return 2; }
    stage "advil: resumed $(tar tzf "$ADVIL_RESUME_IN" | cut -d/ -f1 | sort -u | tr '\n' ' ')from $ADVIL_RESUME_IN"
  fi
  for e in $envs; do
    for r in 1000 5000; do
      ( timeout -s INT -k 120 "$run_s" python3 -m mboil_jax.train --env "$e" --algo advil --behaviour w --expert-trajs 3 \
          --preset paper --epochs "$epochs" --seeds 10 11 12 --rollouts "$r" --run-dir "runs/advil_rollouts/${e}_r$r" \
          --resume --no-progress >> "$LOG/advil_${e}_r$r.log" 2>&1
        stage "advil $e, $r rollouts, $epochs epochs: exit $?" ) &
    done
  done
  wait
  packed=$(python3 experiments/resume_pack.py --unfinished runs/advil_rollouts "$DIR/resume/advil_rollouts.tgz" 2>&1)
  stage "advil: unfinished runs packed for a later run: $packed"
  dirs=$(ls -d runs/advil_rollouts/*_r* 2>/dev/null | while read -r d; do [ -f "$d/summary.json" ] && echo "$d"; done)
  if [ -n "$dirs" ]; then
    # shellcheck disable=SC2086  # a word list
    python3 experiments/summarise_runs.py advil_rollouts $dirs > "$LOG/summarise.log" 2>&1
    cp experiments/results/advil_rollouts.json experiments/results/advil_rollouts.md "$R/" 2>/dev/null
  fi
  ADVIL_DONE=$(echo "$dirs" | grep -c .)
}
