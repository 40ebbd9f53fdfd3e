#!/usr/bin/env bash
# The Adversarial IL rollout count on one GPU, unattended, within BUDGET_S seconds: advil with
# 1000 and with 5000 rollouts per epoch (the paper's "identical hyperparameters" to Algorithm 2,
# and the default) on ROLL_ENVS (default "hopper walker2d"), `w` data, 3 sampled expert
# trajectories, tuning seeds 10-12, the paper preset for ROLL_EPOCHS epochs (default 1000), one
# process per task and count, all side by side; the datasets first on the host's CPU cores. Each
# run is stopped at the budget's end less PACK_S (default 60) at its last checkpoint; the finished
# ones are collected by `experiments/summarise_runs.py advil_rollouts` into
# OUT_DIR/results/advil_rollouts.{json,md} (copy them to experiments/results/ for
# `python experiments/protocol.py`, which pairs the two counts per task).
#   bash experiments/gpu_advil_rollouts.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_advil_rollouts.sh "$@"
ENVS="${ROLL_ENVS:-hopper walker2d}"
PACK=${PACK_S:-60}
EPOCHS=${ROLL_EPOCHS:-1000}

task_datasets "$ENVS" expert w
run_s=$(( $(left) - PACK ))
for e in $ENVS; do
  for r in 1000 5000; do
    ( timeout -s INT -k 120 "$run_s" python3 -m mboil_jax.train --env "$e" --algo advil --behaviour w --expert-trajs 3 \
        --preset paper --epochs "$EPOCHS" --seeds 10 11 12 --rollouts "$r" --run-dir "runs/advil_rollouts/${e}_r$r" \
        --no-progress > "$LOG/advil_${e}_r$r.log" 2>&1
      stage "advil $e, $r rollouts, $EPOCHS epochs: exit $?" ) &
  done
done
wait
dirs=$(ls -d runs/advil_rollouts/*_r* 2>/dev/null | while read -r d; do [ -f "$d/summary.json" ] && echo "$d"; done)
if [ -n "$dirs" ]; then
  # shellcheck disable=SC2086  # a word list
  python3 experiments/summarise_runs.py advil_rollouts $dirs > "$LOG/summarise.log" 2>&1
  cp experiments/results/advil_rollouts.json experiments/results/advil_rollouts.md "$R/" 2>/dev/null
fi
stage "$(echo "$dirs" | grep -c .) runs finished: done"
