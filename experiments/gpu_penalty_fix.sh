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
# TUNE_EPOCHS (default 300): the tuning runs' length (evaluated every 100 epochs).
# ELITE_MEAN_ENVS (default none; e.g. "hopper walker2d") picks tasks also tuned with elite_mean
# (experiments/model_step.py measured it below sample on walker2d, quick preset).
# A stage starts only while the time budget left covers its estimated cost (TUNE_MIN_S,
# TABLE_MIN_S). With PENALTY and LAMBDAS set (PENALTY=<estimator> LAMBDAS="hopper=<l>
# walker2d=<l> halfcheetah=<l>", the choices a finished run recorded in penalty_selection.json),
# stages 1-3 are skipped and only the Table 1 cells run (TABLE_ENVS: which tasks, default all
# three, or PIPE_ENVS); with PENALTY alone, stages 1-2 are skipped (the recorded penalty_selection.json is
# carried over) and the lambda tuning starts after the datasets. PIPE_ENVS (default all three)
# restricts the datasets and the lambda tuning to some tasks: select_penalty.py adds their
# choices to the recorded ones, so the tasks can be tuned in separate runs. The repository is copied to OUT_DIR/repo first, so the run is independent of later edits; results land
# in OUT_DIR/results (cell records in OUT_DIR/results/cells), logs in OUT_DIR/logs.
#   bash experiments/gpu_penalty_fix.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_penalty_fix.sh "$@"
ENVS="${PIPE_ENVS:-hopper halfcheetah walker2d}"
data() { cpu_data "$@"; }

if [ -n "${PENALTY:-}" ] && [ -n "${LAMBDAS:-}" ]; then
  EST=$PENALTY; LAMS=$LAMBDAS
  stage "1-3: skipped (given: estimator $EST, lambda $LAMS); building the datasets"
  for e in $ENVS; do ( for k in expert_det w; do data "$e" "$k"; done > "$LOG/data_$e.log" 2>&1 ) & done
  wait
else
if [ -n "${PENALTY:-}" ]; then  # the estimator a recorded stage 2 chose: straight to the lambda tuning
  EST=$PENALTY
  stage "1-2: skipped (given: estimator $EST); building the datasets"
  cp experiments/results/penalty_selection.json "$R/" 2>/dev/null
  for e in $ENVS; do ( for k in expert_det w; do data "$e" "$k"; done > "$LOG/data_$e.log" 2>&1 ) & done
  wait
else
stage "1: datasets and uncertainty reports (budget ${BUDGET} s)"
for e in $ENVS; do
  # one thread per build outside the policies' products (generate.py runs those on 2 BLAS threads): three builds, each stepping C MuJoCo on up to 8 threads, share
  # the host's cores (with numpy's default threading the 1M builds took 260-390 s there)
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


if [ "$(left)" -lt "${TUNE_MIN_S:-900}" ]; then stage "3: skipped (budget left $(left) s)"; exit 0; fi
stage "3: lambda tuning"
GRID="0 0.05 0.2 0.5"
tune() {  # ENV MODEL_STEP
  python3 experiments/tune_alg2.py --env "$1" --penalty "$EST" --penalty-coefs $GRID --epochs ${TUNE_EPOCHS:-300} --eval-every 100 \
    --policy-stds 0.3 --model-step "$2" --model-finetune-lanes --expert-demos deterministic --out "$R/tune_penalty_$1_$2.json" > "$LOG/tune_$1_$2.log" 2>&1
  stage "tune $1 $2: exit $?"; }
for e in $ENVS; do tune "$e" sample & done
for e in ${ELITE_MEAN_ENVS-}; do tune "$e" elite_mean & done
wait
LAMS=$(python3 experiments/select_penalty.py lambda --tune-files "$R"/tune_penalty_*_sample.json \
       --out "$R/penalty_selection.json" 2>>"$LOG/select.log" | tail -n 1)
if ls "$R"/tune_penalty_*_elite_mean.json > /dev/null 2>&1; then
  python3 experiments/select_penalty.py lambda --tune-files "$R"/tune_penalty_*_elite_mean.json \
    --out "$R/penalty_selection.json" >> "$LOG/select.log" 2>&1
fi
stage "3: lambda per task: $LAMS"
fi

if [ "$(left)" -lt "${TABLE_MIN_S:-660}" ]; then stage "4: skipped (budget left $(left) s)"; exit 0; fi
stage "4: Table 1 alg2 w cells"
for e in ${TABLE_ENVS:-${PIPE_ENVS:-walker2d hopper halfcheetah}}; do
  lam=$(echo "$LAMS" | tr ' ' '\n' | sed -n "s/^$e=//p")
  [ -n "$lam" ] || { stage "table1 $e: no lambda"; continue; }
  # the records run before the fix make table1.py skip these cells: set them aside in this copy
  mkdir -p experiments/results/cells_collapsed_u
  for n in 1 3 10; do
    f="experiments/results/cells/$e-alg2-w-e$n-behaviour-h10.json"; [ -f "$f" ] && mv "$f" experiments/results/cells_collapsed_u/
  done
  ( python3 experiments/table1.py --envs "$e" --trajs 1 3 10 --algos alg2_w --seeds 5 \
      --train-args "--epochs 1000 --penalty $EST --penalty-coef $lam --model-finetune-lanes --expert-demos deterministic" > "$LOG/table1_$e.log" 2>&1
    stage "table1 $e: exit $?"
    cp experiments/results/cells/"$e"-alg2-w-e*-behaviour-h10.json "$R/cells/" 2>/dev/null
    JAX_PLATFORMS=cpu python3 experiments/export_policies.py "$R/policies" runs/table1/"$e"-alg2-w-e*-behaviour-h10 \
      >> "$LOG/table1_$e.log" 2>&1 ) &
done
wait
stage "done"
