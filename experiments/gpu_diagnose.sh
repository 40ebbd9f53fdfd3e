#!/usr/bin/env bash
# Per-sample diagnose reports for recorded Table 1 cells on one GPU, unattended, within BUDGET_S
# seconds. For each cell of DIAG_CELLS (default: Table 1's alg2 w cells at 1 / 3 / 10 / 30
# trajectories on the tasks of DIAG_ENVS, default all three, whose policies are in
# results/policies/): T_l fitted as train fits it for the cell's first seed (paper preset,
# sampled demonstrations; the model cache shares the shared fit between a task's cells) and
# `python -m mboil_jax.diagnose --env ... --seed 0 --policy-file results/policies/<cell>.npz`
# into OUT_DIR/results/diagnose/<cell>/ (uncertainty.json: U against the true one-step error
# per sample for BC's, the trained policy's and random actions' true-env transitions, and the
# one-step error on held-out behaviour and expert transitions), the tasks side by side, the
# datasets first on the host's CPU cores. A cell's run directory is not needed (the discriminator
# and rollout reports need one, so they are not made here); the refit is the cell's procedure on
# the cell's data, not the cell's own fitted parameters.
# `experiments/gpu_pack.sh OUT_DIR DEST SECONDS` packs it, `experiments/gpu_unpack.sh DEST` puts
# the reports into results/diagnose/. DIAG_ARGS: extra diagnose flags (e.g. a shorter fit for a
# check of the script itself: those reports are not the cells').
#   bash experiments/gpu_diagnose.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_diagnose.sh "$@"
ENVS="${DIAG_ENVS:-hopper halfcheetah walker2d}"
PACK=${PACK_S:-30}
CELLS="${DIAG_CELLS:-$(for e in $ENVS; do for n in 1 3 10 30; do echo "$e-alg2-w-e$n-behaviour-h10"; done; done)}"

task_datasets "$ENVS" expert w "w --size 56000 --seed 1"
for e in $ENVS; do
  ( for c in $CELLS; do
      case "$c" in "$e"-*) ;; *) continue;; esac
      pol="experiments/results/policies/$c.npz"
      [ -f "$pol" ] || { stage "diagnose $c: no $pol, skipped"; continue; }
      n=$(echo "$c" | sed -n 's/.*-e\([0-9]*\)-.*/\1/p'); beh=$(echo "$c" | cut -d- -f3)
      s=$(( $(left) - PACK )); [ "$s" -gt 30 ] || { stage "diagnose $c: budget spent, skipped"; break; }
      timeout "$s" python3 -m mboil_jax.diagnose --env "$e" --behaviour "$beh" --expert-trajs "$n" --seed 0 \
        --preset paper --policy-file "$pol" --out-dir "$R/diagnose/$c" ${DIAG_ARGS:-} >> "$LOG/diagnose_$e.log" 2>&1
      stage "diagnose $c: exit $?"
    done ) &
done
wait
stage "$(ls -d "$R"/diagnose/*/ 2>/dev/null | wc -l) diagnose reports: done"
