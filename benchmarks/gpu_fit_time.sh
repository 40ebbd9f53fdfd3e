#!/usr/bin/env bash
# Time to a converged dynamics model on one GPU (benchmarks/fit_time.py), unattended: the hopper
# and walker2d `w` datasets built on the host's CPU cores, then one fit at a time (each timed
# alone) to the reference target in mboil_jax/assets/fit_reference.json, each given what is left
# of the budget: hopper at batch 256 with step size 3e-3 (the best on the 2-core CPU), then batch
# 2048 at 6e-3 on hopper and walker2d. Each fit's last-line JSON (with its curve) is written to
# OUT_DIR/results/fit_time/<name>.json, its log beside it.
#   bash benchmarks/gpu_fit_time.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/../experiments/gpu_pipeline.sh" gpu_fit_time.sh "$@"
F=$R/fit_time; mkdir -p "$F"
stage "datasets (budget ${BUDGET} s)"
for e in hopper walker2d; do cpu_data "$e" w > "$LOG/data_$e.log" 2>&1 & done
wait
REF=mboil_jax/assets/fit_reference.json
fit() {  # NAME ARGS...: one fit, killed when the budget runs out
  local name=$1; shift
  [ "$(left)" -gt 40 ] || { stage "$name: skipped (budget left $(left) s)"; return; }
  timeout "$(left)" python3 benchmarks/fit_time.py "$@" --target-from "$REF" > "$F/$name.json" 2> "$F/$name.err"
  stage "$name: exit $?"
}
fit hopper_b256_lr3e-3 --env hopper --lr 3e-3 --max-epochs 200
fit hopper_b2048_lr6e-3 --env hopper --batch 2048 --lr 6e-3 --max-epochs 300
fit walker2d_b2048_lr6e-3 --env walker2d --batch 2048 --lr 6e-3 --max-epochs 300
stage "done"
