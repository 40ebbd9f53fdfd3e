#!/usr/bin/env bash
# The core experiment set on one GPU: Table 1's hopper cells (bc 20 seeds, advil, alg2 w,
# alg2 n at 1, 3, 10, 30 expert trajectories) and bc vs alg2 w at 1, 3, 10 trajectories on
# walker2d and halfcheetah. Cells of one (env, algo) run as one batch (lanes of one vmapped
# computation). Two streams run side by side, since one leaves the GPU mostly idle:
#   A: the model-based cells and BC, in order of priority;  B: advil (MJX true-env rollouts).
# Datasets are built first (CPU); walker2d's and halfcheetah's while hopper trains.
# Logs go to $LOG (default /tmp/core); every finished cell is recorded under
# experiments/results/cells/ (copy those back to the repository).
#   bash experiments/device_core_set.sh ["extra train flags"]
set -u
cd "$(dirname "$0")/.."
LOG=${LOG:-/tmp/core}
mkdir -p "$LOG"
TA=${1:-}
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.4}  # two streams share the GPU
data() { JAX_PLATFORMS=cpu python3 -m mboil_jax.data make --env "$1" --kind "$2"; }
t1() { python3 experiments/table1.py --train-args "$TA" "$@"; }
{ data hopper expert && data hopper w; } > "$LOG/data_hopper.log" 2>&1
mark() { local tag="$2_$3"; if "$@"; then touch "$LOG/.data_${tag}_done"; else touch "$LOG/.data_${tag}_failed"; fi; }
{ for env in walker2d halfcheetah; do data "$env" expert && mark data "$env" w; done; mark data hopper n; } \
  > "$LOG/data_others.log" 2>&1 &
( t1 --envs hopper --algos advil ) > "$LOG/B_advil_hopper.log" 2>&1 &
(
  t1 --envs hopper --algos alg2_w > "$LOG/A1_alg2w_hopper.log" 2>&1
  t1 --envs hopper --algos bc > "$LOG/A2_bc_hopper.log" 2>&1
  ready() { until [ -f "$LOG/.data_$1_$2_done" ] || [ -f "$LOG/.data_$1_$2_failed" ]; do sleep 5; done; }
  for env in walker2d halfcheetah; do
    ready "$env" w
    t1 --envs "$env" --trajs 1 3 10 --algos bc alg2_w > "$LOG/A3_${env}.log" 2>&1
  done
  ready hopper n
  t1 --envs hopper --algos alg2_n > "$LOG/A5_alg2n_hopper.log" 2>&1
) &
wait
python3 experiments/table1.py --plan-only > "$LOG/table1_plan.log" 2>&1
echo "all streams done" > "$LOG/.all_done"
