#!/usr/bin/env bash
# The uncertainty-penalty fix on one GPU, unattended, in four stages:
#   1. datasets (CPU cores), T_l fitted to early stopping and the per-sample uncertainty
#      report (experiments/uncertainty.py) on hopper, halfcheetah and walker2d;
#   2. the estimator chosen from those reports (select_penalty.py estimator);
#   3. lambda tuned per task on tuning seeds 10-12 (tune_alg2.py; on hopper and walker2d
#      optionally also with --model-step elite_mean), then chosen (select_penalty.py lambda);
#   4. Table 1's alg2 w cells (1, 3, 10 expert trajectories, seeds 0-4) with that penalty.
# Every stage uses the deterministic expert demonstrations (dataset kind expert_det) of the
# cells it replaces, and their 1000 epochs (the paper preset's length when they ran), so old
# and new cells differ in the penalty only.
# The lambda tuning is the procedure every task's lambda comes from, on a GPU or on the
# 2-core CPU alike: the quick preset (its model fit, 200 epochs, evaluated every 50;
# TUNE_PRESET / TUNE_EPOCHS change it), grid 0 / 0.05 / 0.2 / 0.5, policy std 0.3.
# ELITE_MEAN_ENVS (default none; e.g. "hopper walker2d") picks tasks also tuned with elite_mean
# (experiments/model_step.py measured it below sample on walker2d, quick preset).
# A stage starts only while the time budget left covers its estimated cost (TUNE_MIN_S,
# TABLE_MIN_S). PENALTY=<estimator> skips stages 1-2 (the recorded penalty_selection.json is
# carried over). LAMBDAS="hopper=<l> walker2d=<l> ..." gives some tasks' lambda (as a finished
# tuning recorded it in penalty_selection.json): their Table 1 cells start right after the
# datasets, beside the tuning of the other tasks, whose cells follow their own tuning.
# MODEL_TERMINATE=0 runs the tuning and the cells with fixed-horizon model rollouts
# (--no-model-terminate, as the authors' code; files tagged _noterm); NOTERM_ENVS="walker2d ..."
# does so for those tasks only.
# DATA_GENERATOR=1 builds the datasets with generator 1 under OpenBLAS's SkylakeX kernels (needs
# AVX-512: the recorded cells' own bits, e.g. walker2d expert_det 8f1fba5b...) and runs the Table 1
# cells on those files (--expert-data / --behaviour-data), so their before / after pairs seed by
# seed with the records they replace; default 2, the generator of new cells.
# PIPE_ENVS (default all three) picks the tasks; TABLE_ENVS (default PIPE_ENVS) those whose
# cells run; TABLE_TRAJS (default "1 3 10") their expert-trajectory counts; select_penalty.py
# adds each tuned task's choice to the recorded ones, so the tasks can be tuned in separate
# runs. The repository is copied to OUT_DIR/repo first, so the run is independent of later
# edits; results land in OUT_DIR/results (cell records in OUT_DIR/results/cells), logs in
# OUT_DIR/logs.
#   bash experiments/gpu_penalty_fix.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_penalty_fix.sh "$@"
ENVS="${PIPE_ENVS:-hopper halfcheetah walker2d}"
TABLE="${TABLE_ENVS:-$ENVS}"
TRAJS="${TABLE_TRAJS:-1 3 10}"
EST=${PENALTY:-}; LAMS=${LAMBDAS:-}
GEN=${DATA_GENERATOR:-2}
data() { if [ "$GEN" = 1 ]; then OPENBLAS_CORETYPE=SkylakeX cpu_data "$@" --generator 1; else cpu_data "$@"; fi; }
data_args() {  # ENV: the cells' dataset flags under DATA_GENERATOR=1, else none
  [ "$GEN" = 1 ] || return 0
  python3 -c "import sys; from mboil_jax.data.generate import dataset_path as p; e = sys.argv[1]
print(f' --expert-data {p(e, \"expert_det\", None, 0, generator=1)} --behaviour-data {p(e, \"w\", None, 0, generator=1)}')" "$1"
}
lam_of() { echo "$LAMS" | tr ' ' '\n' | sed -n "s/^$1=//p"; }
in_table() { case " $TABLE " in *" $1 "*) return 0;; esac; return 1; }
noterm() { [ "${MODEL_TERMINATE:-1}" = 0 ] && return 0; case " ${NOTERM_ENVS:-} " in *" $1 "*) return 0;; esac; return 1; }
term_arg() { noterm "$1" && echo " --no-model-terminate"; }

if [ -n "$EST" ]; then
  stage "1-2: skipped (given: estimator $EST${LAMS:+, lambda $LAMS}); building the datasets"
  cp experiments/results/penalty_selection.json "$R/" 2>/dev/null
  for e in $ENVS; do ( for k in expert_det w; do data "$e" "$k"; done > "$LOG/data_$e.log" 2>&1 ) & done
  wait
else
stage "1: datasets and uncertainty reports (budget ${BUDGET} s)"
for e in $ENVS; do
  # one thread per build outside the policies' products (generate.py runs those on 2 BLAS
  # threads): three builds, each stepping C MuJoCo on up to 8 threads, share the host's cores
  # (with numpy's default threading the 1M builds took 260-390 s there)
  ( { for k in expert_det w; do data "$e" "$k"; done; data "$e" w --size 56000 --seed 1; } > "$LOG/data_$e.log" 2>&1
    python3 experiments/uncertainty.py --variant default --envs "$e" --results "$R/unc_$e" > "$LOG/unc_$e.log" 2>&1
    stage "uncertainty $e: exit $?" ) &
done
wait
python3 - "$R" $ENVS <<'EOF'
import json, os, sys
root, envs = sys.argv[1], sys.argv[2:]
committed = "experiments/results/uncertainty.json"  # the variants recorded before, kept beside this one
merged = json.load(open(committed)) if os.path.exists(committed) else {}
for e in envs:
    p = os.path.join(root, f"unc_{e}", "uncertainty.json")
    if os.path.exists(p):
        for variant, reps in json.load(open(p)).items():
            merged.setdefault(variant, {}).update(reps)
json.dump(merged, open(os.path.join(root, "uncertainty.json"), "w"), indent=1)
EOF
EST=$(python3 experiments/select_penalty.py estimator --uncertainty "$R/uncertainty.json" \
      --out "$R/penalty_selection.json" 2>>"$LOG/select.log" | tail -n 1)
stage "2: estimator '$EST'"
[ -n "$EST" ] && [ "$EST" != none ] || { stage "no estimator passes on every task: stopping"; exit 1; }
fi

data_check() {  # ENV: under DATA_GENERATOR=1, a stage line saying whether the built files are the recorded cells' data
  [ "$GEN" = 1 ] || return 0
  stage "data $1: $(python3 - "$1" <<'PY' 2>&1 | tail -n 1
import glob, json, sys
from mboil_jax.data.generate import dataset_path
e = sys.argv[1]
have = {k: json.load(open(dataset_path(e, kind, None, 0, generator=1) + ".json"))["sha256"]  # the sidecar's checksum
        for k, kind in (("expert", "expert_det"), ("behaviour", "w"))}
recs = [json.load(open(p)) for p in sorted(glob.glob(f"experiments/results/cells*/{e}-alg2-w-e*-behaviour-h10.json"))]
same = [r for r in recs if (r.get("expert_sha256"), r.get("behaviour_sha256")) == (have["expert"], have["behaviour"])]
print(f"expert {have['expert'][:8]}, behaviour {have['behaviour'][:8]}: the data of {len(same)} of the {len(recs)} "
      f"recorded alg2 w cell records")
PY
)"
}
cells() {  # ENV LAMBDA: Table 1's alg2 w cells of one task, then its policies exported
  local e=$1 lam=$2 term; term=$(term_arg "$1")$(data_args "$1")
  if [ "$(left)" -lt "${TABLE_MIN_S:-660}" ]; then stage "4: table1 $e skipped (budget left $(left) s)"; return; fi
  data_check "$e"
  stage "4: table1 $e, lambda $lam$term"
  # the records run before the fix make table1.py skip these cells: set them aside in this copy
  mkdir -p experiments/results/cells_collapsed_u
  for n in $TRAJS; do
    f="experiments/results/cells/$e-alg2-w-e$n-behaviour-h10.json"; [ -f "$f" ] && mv "$f" experiments/results/cells_collapsed_u/
  done
  python3 experiments/table1.py --envs "$e" --trajs $TRAJS --algos alg2_w --seeds 5 \
    --train-args "--epochs 1000 --penalty $EST --penalty-coef $lam --model-finetune-lanes --expert-demos deterministic$term" > "$LOG/table1_$e.log" 2>&1
  stage "table1 $e: exit $?"
  cp experiments/results/cells/"$e"-alg2-w-e*-behaviour-h10.json "$R/cells/" 2>/dev/null
  JAX_PLATFORMS=cpu python3 experiments/export_policies.py "$R/policies" runs/table1/"$e"-alg2-w-e*-behaviour-h10 \
    >> "$LOG/table1_$e.log" 2>&1
}
tune() {  # ENV MODEL_STEP: the lambda grid on tuning seeds 10-12, then the choice recorded
  local TERM_ARG TAG=""; TERM_ARG=$(term_arg "$1"); [ -n "$TERM_ARG" ] && TAG="_noterm"
  python3 experiments/tune_alg2.py --env "$1" --penalty "$EST" --penalty-coefs 0 0.05 0.2 0.5 \
    --preset "${TUNE_PRESET:-quick}" --epochs "${TUNE_EPOCHS:-200}" --eval-every 50 --policy-stds 0.3 \
    --model-step "$2" --model-finetune-lanes --expert-demos deterministic$TERM_ARG \
    --out "$R/tune_penalty_$1_$2$TAG.json" > "$LOG/tune_$1_$2$TAG.log" 2>&1
  stage "3: tune $1 $2$TAG: exit $?"
  [ -f "$R/tune_penalty_$1_$2$TAG.json" ] || return 1
  flock "$R/.select.lock" python3 experiments/select_penalty.py lambda --tune-files "$R/tune_penalty_$1_$2$TAG.json" \
    --out "$R/penalty_selection.json" 2>>"$LOG/select.log" | tail -n 1
}

for e in $TABLE; do lam=$(lam_of "$e"); [ -n "$lam" ] && cells "$e" "$lam" & done
TUNE=""; for e in $ENVS; do [ -n "$(lam_of "$e")" ] || TUNE="$TUNE $e"; done
if [ -n "$TUNE" ]; then
  if [ "$(left)" -lt "${TUNE_MIN_S:-400}" ]; then stage "3: skipped (budget left $(left) s)"
  else
    stage "3: lambda tuning:$TUNE"
    for e in $TUNE; do
      ( lam=$(tune "$e" sample | sed -n "s/^$e=//p"); stage "3: lambda $e: ${lam:-none}"
        [ -n "$lam" ] && in_table "$e" && cells "$e" "$lam" ) &
    done
    for e in ${ELITE_MEAN_ENVS-}; do tune "$e" elite_mean > /dev/null & done
  fi
fi
wait
stage "done"
