#!/usr/bin/env bash
# The Adversarial IL rollout count on one GPU, unattended, within BUDGET_S seconds: advil with
# 1000 and with 5000 rollouts per epoch (the paper's "identical hyperparameters" to Algorithm 2,
# and the default) on ROLL_ENVS (default "hopper walker2d"), `w` data, 3 sampled expert
# trajectories, tuning seeds 10-12, the paper preset for ROLL_EPOCHS epochs (default 1000), one
# process per task and count, all side by side; the datasets first on the host's CPU cores. Each
# run is stopped at the budget's end less PACK_S (default 60) at its last checkpoint; the finished
# ones are collected by `experiments/summarise_runs.py advil_rollouts` into
# OUT_DIR/results/advil_rollouts.{json,md} (copy them to experiments/results/ for
# `python experiments/protocol.py`, which pairs the two counts per task), the unfinished ones
# packed for ADVIL_RESUME_IN on a later machine (gpu_pipeline.sh's advil_arms).
#   bash experiments/gpu_advil_rollouts.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_advil_rollouts.sh "$@"
ENVS="${ROLL_ENVS:-hopper walker2d}"
PACK=${PACK_S:-60}
EPOCHS=${ROLL_EPOCHS:-1000}

task_datasets "$ENVS" expert w
run_s=$(( $(left) - PACK ))
mkdir -p "$DIR/resume"
advil_arms "$ENVS" "$EPOCHS" "$run_s" || exit 2
stage "$ADVIL_DONE runs finished: done"
