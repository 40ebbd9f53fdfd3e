#!/usr/bin/env bash
# Table 1's advil cells on hopper (1, 3, 10, 30 expert trajectories, 3 seeds, one batch of 12
# lanes) on one GPU, alone: the hopper datasets are built first (on the CPU, as in
# gpu_core_set.sh, so their checksums match the other hopper cells), then the batch runs
# with the GPU to itself. Resumes from the run directories' checkpoints where they exist.
# Logs go to $LOG (default /tmp/core); `$LOG/.all_done` marks the end (gpu_collect.sh).
#   bash experiments/gpu_advil_hopper.sh ["extra train flags"]
set -u
cd "$(dirname "$0")/.."
. experiments/gpu_lib.sh "$@"
data hopper expert & data hopper w & wait
python3 experiments/table1.py --train-args "$TA" --envs hopper --algos advil > "$LOG/B_advil_hopper.log" 2>&1
echo "table1 advil hopper: exit $?" >> "$LOG/B_advil_hopper.log"
python3 experiments/table1.py --plan-only > "$LOG/table1_plan.log" 2>&1
echo "done" > "$LOG/.all_done"
