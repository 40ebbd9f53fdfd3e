#!/usr/bin/env bash
# The protocol rows still to measure at the paper's settings (experiments/results/protocol.md,
# "Pending") on one GPU, unattended, all side by side within BUDGET_S seconds, on ROWS_ENVS
# (default "hopper walker2d"), `w` data, 3 expert trajectories, tuning seeds 10-12, the paper
# preset, each task's recorded lambda (penalty_selection.json), policy std 0.3:
#   fit    alg2's score with T_l fitted as the capped cells ran it (--model-max-epochs 30
#          --model-finetune-epochs 3) and to the preset's early stopping (tune_alg2.py, FIT_EPOCHS
#          epochs, default 1000) -> OUT_DIR/results/fit_score/ENV_{capped,early}.json
#   demos  alg2's score with deterministic and with sampled demonstrations (tune_alg2.py
#          --expert-demos, DEMO_EPOCHS epochs, default 1000) -> OUT_DIR/results/alg2_demos/ENV_D.json
#   advil  Adversarial IL with 1000 and with 5000 rollouts per epoch (ROLL_EPOCHS epochs, default
#          1000; trainer runs, checkpointed) -> OUT_DIR/results/advil_rollouts.{json,md}
#   lambda the penalty grid (LAMBDA_GRID, default 0 0.05 0.2 0.5; BC weight 2, policy std 0.3) at the
#          paper preset for LAMBDA_EPOCHS epochs (default 2000, the tables' length; tune_alg2.py, the
#          grid a vmap axis) on the behaviour data LAMBDA_BEHAVIOUR (default w; n tunes the n cells'
#          own lambda) -> OUT_DIR/results/tune_penalty_ENV_sample_paper.json (_n.json on n);
#          `python experiments/select_penalty.py lambda --tune-files ...` records its choice under
#          the task's paper-preset key (with /n on n), which common.tuned_penalty prefers to the
#          quick preset's. With THEN_TABLES (e.g. "horizon" or
#          "table1 horizon"), as soon as a task's grid has finished: that choice is made here (one
#          task at a time, OUT_DIR/results/penalty_selection.json), then the task's stale and missing
#          cells of those tables run with it for the budget left (experiments/gpu_run_all.sh into
#          OUT_DIR/then_ENV, behaviour THEN_BEHAVIOURS, default LAMBDA_BEHAVIOUR); their records and policies are
#          copied into OUT_DIR/results every 10 s, the stale index merged
# ROWS (default "fit demos advil") picks the rows. The datasets come first, on the host's CPU
# cores; then every (row, task, arm) is its own process. Runs that need the same fit (the early
# arm and the sampled arm share the shared fit and its fine-tunes) fit it once: the model cache's
# lock; where both rows run at the same length, the sampled arm of "demos" is the early arm of
# "fit" (the same run: its file is copied). Every process is stopped at the budget's end less PACK_S (default 60); a tune_alg2.py arm
# stops on its own (--time-budget-s) STOP_S (default 120: a chunk and the final evaluation) before that and
# leaves its progress (RECORD without .json, then .partial_stdS.json, the evaluation curves so far, which
# select_penalty.py refuses; and the folder .partial_stdS, the lanes' models and newest checkpoints), an
# advil run its last checkpoint (packed for ADVIL_RESUME_IN, gpu_pipeline.sh's advil_arms). TUNE_RESUME_IN=<a folder of such progress laid out as OUT_DIR/results,
# or gpu_pack.sh's resume_tune.tgz; relative to the repository> puts it where the same arms continue. Copy the finished
# results into experiments/results/ and run `python experiments/protocol.py` for the rows.
#   bash experiments/gpu_protocol_rows.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_protocol_rows.sh "$@"
ENVS="${ROWS_ENVS:-hopper walker2d}"; ROWS="${ROWS:-fit demos advil}"
PACK=${PACK_S:-60}
has() { case " $ROWS " in *" $1 "*) return 0;; esac; return 1; }
LAM_B=${LAMBDA_BEHAVIOUR:-w}; LAM_SUFFIX=""; [ "$LAM_B" = w ] || LAM_SUFFIX="_$LAM_B"
data="expert w"; has demos && data="expert expert_det w"
has lambda && [ "$LAM_B" != w ] && data="$data $LAM_B"
[ "$ROWS" = lambda ] && [ "$LAM_B" != w ] && data="expert $LAM_B"  # the grid on n alone needs no w data
# shellcheck disable=SC2086  # a word list
task_datasets "$ENVS" $data
run_s=$(( $(left) - PACK ))
stage "rows $ROWS on $ENVS, ${run_s} s"
mkdir -p "$R/fit_score" "$R/alg2_demos"
if [ -n "${TUNE_RESUME_IN:-}" ]; then  # earlier arms' progress, where the same arms look for it
  from=$TUNE_RESUME_IN
  if [ -f "$from" ]; then  # gpu_pack.sh's resume_tune.tgz (results/...)
    mkdir -p "$DIR/tune_resume_in" && tar xzf "$from" -C "$DIR/tune_resume_in" \
      || { stage "resume: $from is not a readable archive"; exit 2; }
    from="$DIR/tune_resume_in/results"
  fi
  [ -d "$from" ] || { stage "resume: TUNE_RESUME_IN=$TUNE_RESUME_IN is neither a folder nor an archive"; exit 2; }
  found=$(cd "$from" && find . -name '*.partial_std*' -prune | sort)
  for p in $found; do mkdir -p "$R/$(dirname "$p")"; cp -r "$from/$p" "$R/$p"; done
  stage "resume: $(echo "$found" | grep -c .) progress files and folders from $TUNE_RESUME_IN"
fi
lambda() { python3 -c "import json, sys; print(json.load(open('experiments/results/penalty_selection.json'))['lambda'][sys.argv[1] + '/aleatoric/sample/quick']['choice'])" "$1"; }
# tune ENV NAME RECORD EPOCHS LAMBDAS ARGS...: one tune_alg2.py arm, stopped at the budget's end
tune() {
  local e=$1 name=$2 record=$3 epochs=$4 lams=$5; shift 5
  # shellcheck disable=SC2086  # the lambdas are a word list
  timeout -s INT -k 60 "$run_s" python3 experiments/tune_alg2.py --env "$e" --preset paper --epochs "$epochs" \
    --eval-every 100 --penalty-coefs $lams --policy-stds 0.3 --bc-coefs 2.0 --model-finetune-lanes "$@" \
    --time-budget-s $(( run_s > ${STOP_S:-120} ? run_s - ${STOP_S:-120} : 0 )) --out "$record" >> "$LOG/${name}_$e.log" 2>&1
  stage "$name $e: exit $?"
}
# then_cells ENV: the task's paper-preset lambda from its finished grid, then its THEN_TABLES cells with it
then_cells() {
  local e=$1 rec="$R/tune_penalty_$1_sample_paper${LAM_SUFFIX}.json" lam s p rc
  [ -f "$rec" ] || { stage "then $e: the grid did not finish, no choice, no cells"; return 0; }
  cp "$rec" experiments/results/
  until mkdir experiments/results/.selection_lock 2> /dev/null; do sleep 1; done  # one task's choice at a time
  lam=$(python3 experiments/select_penalty.py lambda --tune-files "experiments/results/$(basename "$rec")" \
          2>> "$LOG/select_$e.log" | tail -n 1)
  cp experiments/results/penalty_selection.json experiments/results/penalty_selection_lambda.md "$R/" 2>/dev/null
  rmdir experiments/results/.selection_lock
  stage "then $e: lambda at the paper preset: ${lam:-none (select_penalty.py failed: logs/select_$e.log)}"
  [ -n "$lam" ] || return 0
  s=$(( $(left) - PACK ))
  [ "$s" -gt 120 ] || { stage "then $e: ${s} s left, no cells"; return 0; }
  stage "then $e: tables ${THEN_TABLES}, ${s} s"
  CACHE_IN="" PARTIAL="" RUN_TABLES="$THEN_TABLES" RUN_ENVS="$e" RUN_BEHAVIOURS="${THEN_BEHAVIOURS:-$LAM_B}" \
    bash experiments/gpu_run_all.sh "$DIR/then_$e" "$s" > "$LOG/then_$e.log" 2>&1 &
  p=$!
  while kill -0 "$p" 2> /dev/null; do sleep 10; then_sync "$e"; done
  wait "$p"; rc=$?
  then_sync "$e"
  stage "then $e: cells exit $rc"
}
then_sync() {  # ENV: the chained cells' records, policies, logs and stale index into R
  local d="$DIR/then_$1"
  [ -d "$d/results" ] || return 0
  mkdir -p "$R/cells" "$R/policies" "$R/cells_stale" "$LOG/then_$1"
  cp -p "$d"/results/cells/*.json "$R/cells/" 2>/dev/null
  cp -p "$d"/results/policies/*.npz "$R/policies/" 2>/dev/null
  cp -p "$d"/logs/* "$LOG/then_$1/" 2>/dev/null
  [ -f "$d/results/cells_stale/reasons.json" ] || return 0
  until mkdir "$R/cells_stale/.lock" 2> /dev/null; do sleep 1; done
  python3 - "$R/cells_stale/reasons.json" "$d/results/cells_stale/reasons.json" <<'PY'
import json, os, sys
out, new = sys.argv[1], json.load(open(sys.argv[2]))
merged = {**(json.load(open(out)) if os.path.exists(out) else {}), **new}
with open(out + ".tmp", "w") as f:
    json.dump(merged, f)
os.replace(out + ".tmp", out)
PY
  rmdir "$R/cells_stale/.lock"
  return 0
}
shared_arm=""  # the demos row's sampled arm is the fit row's early arm
has fit && has demos && [ "${FIT_EPOCHS:-1000}" = "${DEMO_EPOCHS:-1000}" ] && shared_arm=1
for e in $ENVS; do
  if has fit; then
    tune "$e" fit_capped "$R/fit_score/${e}_capped.json" "${FIT_EPOCHS:-1000}" "$(lambda "$e")" --model-max-epochs 30 --model-finetune-epochs 3 &
    tune "$e" fit_early "$R/fit_score/${e}_early.json" "${FIT_EPOCHS:-1000}" "$(lambda "$e")" &
  fi
  if has demos; then
    for d in deterministic sampled; do
      [ "$d" = sampled ] && [ -n "$shared_arm" ] && continue
      tune "$e" "demos_$d" "$R/alg2_demos/${e}_$d.json" "${DEMO_EPOCHS:-1000}" "$(lambda "$e")" --expert-demos "$d" &
    done
  fi
  if has lambda; then
    ( tune "$e" lambda "$R/tune_penalty_${e}_sample_paper${LAM_SUFFIX}.json" "${LAMBDA_EPOCHS:-2000}" \
        "${LAMBDA_GRID:-0 0.05 0.2 0.5}" --behaviour "$LAM_B"
      [ -n "${THEN_TABLES:-}" ] && then_cells "$e" ) &
  fi
done
if has advil; then mkdir -p "$DIR/resume"; advil_arms "$ENVS" "${ROLL_EPOCHS:-1000}" "$run_s" & fi
wait
if [ -n "$shared_arm" ]; then
  for e in $ENVS; do
    [ -f "$R/fit_score/${e}_early.json" ] && cp "$R/fit_score/${e}_early.json" "$R/alg2_demos/${e}_sampled.json" \
      && stage "demos $e sampled: the fit row's early arm (the same run)"
  done
fi
advil_done=$(ls -d runs/advil_rollouts/*_r* 2>/dev/null | while read -r d; do [ -f "$d/summary.json" ] && echo "$d"; done | grep -c .)
stage "$(ls "$R"/fit_score/*.json "$R"/alg2_demos/*.json "$R"/tune_penalty_*.json 2>/dev/null | wc -l) alg2 arms, $advil_done advil runs finished, $(ls "$R"/cells/*.json 2>/dev/null | wc -l) cell records: done"
