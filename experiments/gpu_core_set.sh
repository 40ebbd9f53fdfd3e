#!/usr/bin/env bash
# The core experiment set on one GPU: Table 1's hopper cells (bc 20 seeds, advil, alg2 w,
# alg2 n at 1, 3, 10, 30 expert trajectories) and bc vs alg2 w at 1, 3, 10 trajectories on
# walker2d and halfcheetah. Cells of one (env, algo) run as one batch (lanes of one vmapped
# computation), and the batches run as concurrent processes: one such process leaves the
# GPU mostly idle (small kernels), so several share it well; wall times are measured under
# that sharing. alg2 w runs 5 seeds (Figure 1 is drawn from its 3-trajectory cells), alg2 n
# and advil 3, bc 20. Datasets are built first, on the CPU, each as soon as a stream needs it.
# Logs go to $LOG (default /tmp/core); every finished cell is recorded under
# experiments/results/cells/ (copy those back to the repository).
#   bash experiments/gpu_core_set.sh ["extra train flags"]
set -u
cd "$(dirname "$0")/.."
. experiments/gpu_lib.sh "$@"
BC=${BC-bc}  # BC=  leaves the bc cells out (e.g. run on a CPU instead)
# ADVIL_ARGS: extra flags for the advil cells only (e.g. --rollouts 1000 where GPU time is short)
t1() { python3 experiments/table1.py --train-args "$TA" "$@"; echo "table1 $*: exit $?"; }
{ data hopper expert && data hopper w && touch "$LOG/.hopper_w"; data hopper n && touch "$LOG/.hopper_n"; } &
{ data walker2d expert && data walker2d w && touch "$LOG/.walker2d_w"; } &
{ data halfcheetah expert && data halfcheetah w && touch "$LOG/.halfcheetah_w"; } &
ready() { until [ -f "$LOG/.$1" ]; do sleep 3; done; }
fig1() { if [ -f "experiments/results/figure1_$1.json" ]; then echo "figure1 $1: recorded"; return; fi
         if [ ! -d "runs/table1/$1-alg2-w-e3-behaviour-h10/models" ]; then fig1_run "$1"; return; fi
         python3 experiments/figure1.py --run-dirs "runs/table1/$1-alg2-w-e3-behaviour-h10" > "$LOG/figure1_$1.log" 2>&1
         echo "figure1 $1: exit $?" >> "$LOG/figure1_$1.log"; }
# Figure 1 reads the models of a finished 3-trajectory alg2 w run; hopper's Table 1 cells
# may be recorded already (and their run directories elsewhere), so hopper's comes from
# its own run of that cell under runs/figure1 (its summary is kept beside Figure 1's record)
fig1_run() { python3 -m mboil_jax.train --env "$1" --algo alg2 --behaviour w --expert-trajs 3 --seeds 0 1 2 3 4 \
               --preset paper $TA --run-dir "runs/figure1/$1-alg2-w-e3" --no-progress > "$LOG/figure1_run_$1.log" 2>&1
             echo "figure1 run $1: exit $?" >> "$LOG/figure1_run_$1.log"
             python3 experiments/figure1.py --run-dirs "runs/figure1/$1-alg2-w-e3" > "$LOG/figure1_$1.log" 2>&1
             echo "figure1 $1: exit $?" >> "$LOG/figure1_$1.log"; }
( ready hopper_w; t1 --envs hopper --algos alg2_w --seeds 5 > "$LOG/A_alg2w_hopper.log" 2>&1; touch "$LOG/.hopper_alg2w"
  ready hopper_n; t1 --envs hopper --algos alg2_n > "$LOG/A_alg2n_hopper.log" 2>&1 ) &
( ready hopper_w; if [ -f experiments/results/figure1_hopper.json ]; then echo "figure1 hopper: recorded"; else fig1_run hopper; fi ) &
# advil (rollouts in the true MJX env) is the heaviest batch: it starts once the headline
# alg2 w cells of hopper are done, so it does not slow them down
( ready hopper_alg2w; TA="$TA ${ADVIL_ARGS:-}" t1 --envs hopper --algos advil > "$LOG/B_advil_hopper.log" 2>&1 ) &
( ready walker2d_w; t1 --envs walker2d --trajs 1 3 10 --algos $BC alg2_w --seeds 5 > "$LOG/C_walker2d.log" 2>&1
  touch "$LOG/.walker2d_alg2w"; fig1 walker2d ) &
( ready halfcheetah_w; t1 --envs halfcheetah --trajs 1 3 10 --algos $BC alg2_w --seeds 5 > "$LOG/D_halfcheetah.log" 2>&1
  touch "$LOG/.halfcheetah_alg2w"; fig1 halfcheetah ) &
# EXTRAS=1 (default): once the core alg2 w cells of walker2d and halfcheetah are done (so they
# do not slow them down), Table 3's alg2_expert cells on the three tasks and Table 2's hopper
# start states in one stream, the hopper rollout-length / penalty study in another (3 seeds)
if [ "${EXTRAS:-1}" = 1 ]; then
  ( ready walker2d_alg2w; ready halfcheetah_alg2w
    xa table3 --algos alg2_expert > "$LOG/E_table3.log" 2>&1
    xa table2 --envs hopper --starts initial expert arbitrary > "$LOG/E_table2.log" 2>&1 ) &
  ( ready walker2d_alg2w; ready halfcheetah_alg2w; xa horizon --envs hopper > "$LOG/F_horizon.log" 2>&1 ) &
fi
wait
python3 experiments/table1.py --plan-only > "$LOG/table1_plan.log" 2>&1
echo "all streams done" > "$LOG/.all_done"
