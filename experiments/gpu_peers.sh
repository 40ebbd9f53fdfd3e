#!/usr/bin/env bash
# The peers grid (experiments/peers.py: bc, dwbc, demodice, iswbc on every task x behaviour
# {w, n, mix} x {1, 3, 10} expert trajectories, 5 seeds) on one GPU, unattended.
# Datasets are built first on the CPU cores (one thread each outside the policies' products,
# which run on 2 BLAS threads); then one process per (task, method) runs that method's cells
# (the three trajectory counts of a behaviour as one batch), all processes sharing the GPU. Each process stops at the time budget (cells it
# finished stay recorded; peers.py resumes the others). The repository is copied to
# OUT_DIR/repo first; cell records land in OUT_DIR/results/cells, peers.{md,json,png} in
# OUT_DIR/results, logs in OUT_DIR/logs. ENVS / ALGOS / BEHAVIOURS narrow the grid.
#   bash experiments/gpu_peers.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_peers.sh "$@"
ENVS=${ENVS:-"hopper halfcheetah walker2d"}
ALGOS=${ALGOS:-"bc dwbc demodice iswbc"}
BEHAVIOURS=${BEHAVIOURS:-"w n mix"}

stage "datasets (budget ${BUDGET} s)"
for e in $ENVS; do
  ( for k in expert $BEHAVIOURS; do
      cpu_data "$e" "$k"
    done > "$LOG/data_$e.log" 2>&1 ) &
done
wait
stage "cells"
for e in $ENVS; do
  for m in $ALGOS; do
    ( timeout "$(left)" python3 experiments/peers.py --envs "$e" --algos "$m" --behaviours $BEHAVIOURS \
        > "$LOG/peers_${e}_$m.log" 2>&1
      stage "peers $e $m: exit $?" ) &
  done
done
wait
cp experiments/results/cells/*-expert-demos-sampled.json "$R/cells/" 2>/dev/null
python3 experiments/peers.py --plan-only > "$LOG/peers_plan.log" 2>&1
cp experiments/results/peers.md experiments/results/peers.json experiments/results/peers.png "$R/" 2>/dev/null
stage "done"
