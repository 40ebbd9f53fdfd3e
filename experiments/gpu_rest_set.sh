#!/usr/bin/env bash
# The remaining cells after gpu_hopper_set.sh, as concurrent streams on one GPU (one
# process each): hopper's lambda 0.2 cell of the penalty study (horizon.py skips the cells
# already recorded), and Table 2's initial / expert / arbitrary start states on halfcheetah
# and on walker2d. Datasets are built first on the CPU (the same bits as the other cells'
# data); each stream fits its task's shared behaviour model itself (one stream per task).
# AFTER=FILE: the streams wait for FILE after the datasets are built (e.g. while a
# benchmark has the GPU to itself). Logs in $LOG (default /tmp/core); `$LOG/.all_done`
# marks the end (gpu_collect.sh).
#   bash experiments/gpu_rest_set.sh ["extra train flags"]
set -u
cd "$(dirname "$0")/.."
. experiments/gpu_lib.sh "$@"
for e in hopper halfcheetah walker2d; do data $e expert & data $e w & done; wait
if [ -n "${AFTER:-}" ]; then until [ -f "$AFTER" ]; do sleep 3; done; fi
( xa horizon --envs hopper > "$LOG/F_horizon.log" 2>&1 ) &
( xa table2 --envs halfcheetah --starts initial expert arbitrary > "$LOG/E_table2_halfcheetah.log" 2>&1 ) &
( xa table2 --envs walker2d --starts initial expert arbitrary > "$LOG/E_table2_walker2d.log" 2>&1 ) &
wait
for t in table2 horizon; do python3 "experiments/$t.py" --plan-only > "$LOG/${t}_plan.log" 2>&1; done
echo "done" > "$LOG/.all_done"
