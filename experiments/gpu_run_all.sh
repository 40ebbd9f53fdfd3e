#!/usr/bin/env bash
# The stale and missing cells of the selected tables (experiments/run_all.py --run) on one GPU,
# unattended, within BUDGET_S seconds:
#   1. the datasets on the host's CPU cores, the tasks in parallel (each task's sampled expert
#      demonstrations and its `w` and `n` behaviour data, or those of RUN_BEHAVIOURS);
#   2. run_all.py --run with the budget left less PACK_S (default 60): it sets each stale record
#      aside (results/cells_stale/, with its reasons), runs the cells grouped as the table scripts
#      group them (a task's trajectory counts are lanes of one batch), up to CONCURRENCY groups
#      at once (default 3), each with the paper preset and, where penalised, its task's tuned
#      lambda (results/penalty_selection.json), and stops the groups still running at the
#      budget's end at their last checkpoint;
#   3. every record that lands is copied within 30 s into OUT_DIR/results/cells (with
#      cells_stale/reasons.json and the plan, run_all.{json,md}), and the finished cells'
#      policies into OUT_DIR/results/policies.
# `experiments/gpu_pack.sh OUT_DIR DEST SECONDS` packs what is there, as often as it is called;
# `experiments/gpu_unpack.sh DEST` puts it into the repository. RUN_TABLES (default table1),
# RUN_ENVS (default all three tasks), RUN_ALGOS (default every algorithm), RUN_BEHAVIOURS (default
# every behaviour dataset), RUN_CELLS (shell patterns of cell names, e.g. "*-alg2-w-e3-initial-h10")
# and TRAIN_ARGS (extra
# flags for every cell, recorded in its command) select the cells; RUN_ABLATION=TAG runs them,
# current ones included, as ablations with TRAIN_ARGS (records in results/cells_ablation/
# <cell>--TAG.json, copied to OUT_DIR/results/cells_ablation; run_all.py --ablation); RUN_DATA
# replaces the datasets stage 1 builds (default "expert" and the behaviour datasets; e.g.
# "expert_det w" for an ablation with --expert-demos deterministic); RUN_DIAGNOSE (trajectory
# counts, e.g. "3 10") then runs `python -m mboil_jax.diagnose --run-dir` on each finished cell of
# those counts (seed index 0; the tasks side by side, DIAG_S seconds kept for it, default 300)
# into OUT_DIR/results/diagnose/<cell>/; CACHE_IN (gpu_pipeline.sh) brings fitted models and
# datasets. PARTIAL=1 starts groups the budget does not cover too (run_all.py --partial: a cell
# longer than one budget, e.g. Adversarial IL at the paper's settings, runs in pieces); the groups
# stopped at the budget's end are packed, newest checkpoint only, into OUT_DIR/resume/run_all.tgz
# (experiments/resume_pack.py; gpu_pack.sh brings it as resume_run_all.tgz, gpu_unpack.sh keeps it
# as runs/resume/run_all.tgz), and RESUME_IN=<that file, relative to the repository> unpacks it
# under runs/run_all before stage 2, so the next run continues them from their checkpoints.
#   bash experiments/gpu_run_all.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_run_all.sh "$@"
ENVS="${RUN_ENVS:-hopper halfcheetah walker2d}"
TABLES="${RUN_TABLES:-table1}"
PACK=${PACK_S:-60}; [ -n "${PARTIAL:-}" ] && PACK=${PACK_S:-150}  # a stopped group finishes its chunk first

# shellcheck disable=SC2086  # the kinds are a word list
task_datasets "$ENVS" ${RUN_DATA:-expert ${RUN_BEHAVIOURS:-w n}}

if [ -n "${RESUME_IN:-}" ]; then
  [ -f "$RESUME_IN" ] || { stage "resume: RESUME_IN=$RESUME_IN does not exist"; exit 2; }
  mkdir -p runs/run_all && tar xzf "$RESUME_IN" -C runs/run_all || { stage "resume: $RESUME_IN is not a readable archive"; exit 2; }
  stage "resume: $(tar tzf "$RESUME_IN" | cut -d/ -f1 | sort -u | tr '\n' ' ')from $RESUME_IN"
fi

mkdir -p "$R/cells_stale" "$R/cells_ablation"
touch "$DIR/.run_start"
sync_records() {  # the records written since the run started, the stale index and the plan
  find experiments/results/cells -name '*.json' -newer "$DIR/.run_start" -exec cp -p {} "$R/cells/" \;
  find experiments/results/cells_ablation -name '*.json' -newer "$DIR/.run_start" -exec cp -p {} "$R/cells_ablation/" \; 2>/dev/null
  cp -p experiments/results/cells_stale/reasons.json "$R/cells_stale/" 2>/dev/null
  cp -p experiments/results/run_all.json experiments/results/run_all.md "$R/" 2>/dev/null
  return 0
}
( while :; do sync_records; sleep 30; done ) &
SYNC=$!

DIAG=0; [ -n "${RUN_DIAGNOSE:-}" ] && DIAG=${DIAG_S:-300}
run_s=$(( $(left) - PACK - DIAG ))
if [ "$run_s" -le 0 ]; then
  stage "2: skipped (budget left $(left) s, ${PACK} s kept for packing)"
else
  stage "2: run_all --run, ${run_s} s: tables $TABLES, tasks $ENVS${RUN_ALGOS:+, algorithms $RUN_ALGOS}${RUN_BEHAVIOURS:+, behaviour $RUN_BEHAVIOURS}${RUN_CELLS:+, cells $RUN_CELLS}${RUN_ABLATION:+, ablation $RUN_ABLATION: $TRAIN_ARGS}"
  set -f  # RUN_CELLS's patterns reach run_all.py as they are
  # shellcheck disable=SC2086  # the lists are word lists
  python3 experiments/run_all.py --run --budget-s "$run_s" --tables $TABLES --envs $ENVS \
    ${RUN_ALGOS:+--algos $RUN_ALGOS} ${RUN_BEHAVIOURS:+--behaviours $RUN_BEHAVIOURS} ${RUN_CELLS:+--cells $RUN_CELLS} --concurrency "${CONCURRENCY:-3}" \
    ${RUN_ABLATION:+--ablation $RUN_ABLATION} ${PARTIAL:+--partial} \
    ${TRAIN_ARGS:+--train-args "$TRAIN_ARGS"} > "$LOG/run_all.log" 2>&1
  rc=$?; set +f
  stage "2: run_all: exit $rc"
  rr=runs/run_all; [ -n "${RUN_ABLATION:-}" ] && rr=runs/run_all-$RUN_ABLATION
  packed=$(python3 experiments/resume_pack.py experiments/results/run_all.json "$rr" "$DIR/resume/run_all.tgz" 2>&1)
  stage "2: stopped groups packed for a later run: $packed"
fi
kill "$SYNC" 2>/dev/null
sync_records
dirs=$(for f in $(ls "$R"/cells/*.json 2>/dev/null); do
         d="runs/run_all/$(basename "$f" .json)"; [ -f "$d/summary.json" ] && echo "$d"; done)
if [ -n "$dirs" ]; then
  # shellcheck disable=SC2086
  JAX_PLATFORMS=cpu python3 experiments/export_policies.py "$R/policies" $dirs >> "$LOG/run_all.log" 2>&1
fi
if [ -n "${RUN_DIAGNOSE:-}" ]; then
  diag_s=$(( $(left) - PACK ))
  stage "3: diagnose (trajectory counts $RUN_DIAGNOSE, ${diag_s} s)"
  for e in $ENVS; do
    ( for f in "$R"/cells/"$e"-*.json; do
        [ -f "$f" ] || continue; c=$(basename "$f" .json); n=$(echo "$c" | sed -n 's/.*-e\([0-9]*\)-.*/\1/p')
        case " $RUN_DIAGNOSE " in *" $n "*) ;; *) continue;; esac
        [ -f "runs/run_all/$c/summary.json" ] || continue
        [ "$(( $(left) - PACK ))" -gt 30 ] || break
        timeout "$(( $(left) - PACK ))" python3 -m mboil_jax.diagnose --run-dir "runs/run_all/$c" \
          --out-dir "$R/diagnose/$c" >> "$LOG/diagnose_$e.log" 2>&1
        stage "3: diagnose $c: exit $?"
      done ) &
  done
  wait
fi
stage "3: $(ls "$R"/cells/*.json "$R"/cells_ablation/*.json 2>/dev/null | wc -l) records: done"
