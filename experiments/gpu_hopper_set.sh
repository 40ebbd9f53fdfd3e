#!/usr/bin/env bash
# The rest of hopper's experiment cells on one GPU, as concurrent streams (one process each,
# sharing the GPU): Table 1's alg2 w (5 seeds) and alg2 n (3 seeds) cells re-run under the
# current penalty default (their records from before `--penalty-scale data`, which used the
# raw penalty, move to experiments/results/cells_raw_penalty/ in this working copy first),
# Table 2's initial / expert / arbitrary start states, and the rollout-length / penalty
# study's remaining cells (H = 15, 25; lambda 0 and 4 x default), and Table 3's alg2_expert
# on halfcheetah and walker2d (models fitted on the 3 given expert trajectories only; their
# expert datasets are built here too). The hopper datasets are
# built first on the CPU (as in gpu_core_set.sh, so their checksums match the other
# hopper cells); the streams that use the shared behaviour-w model wait until the first
# one has fitted it, so it is fitted once. AFTER=FILE: the streams wait for FILE after the
# datasets are built (e.g. while a benchmark has the GPU to itself). Logs in $LOG (default /tmp/core);
# `$LOG/.all_done` marks the end (gpu_collect.sh).
#   bash experiments/gpu_hopper_set.sh ["extra train flags"]
set -u
cd "$(dirname "$0")/.."
. experiments/gpu_lib.sh "$@"
python3 - <<'PY'
import glob, json, os
os.makedirs("experiments/results/cells_raw_penalty", exist_ok=True)
for f in sorted(glob.glob("experiments/results/cells/hopper-alg2-[wn]-e*-behaviour-h10.json")):
    if json.load(open(f)).get("penalty_scale") is None:  # recorded before the flag: the raw penalty
        os.replace(f, f.replace("/cells/", "/cells_raw_penalty/"))
        print("superseded (raw penalty):", f)
PY
data hopper expert & data hopper w & data hopper n & data halfcheetah expert & data walker2d expert & wait
if [ -n "${AFTER:-}" ]; then until [ -f "$AFTER" ]; do sleep 3; done; fi
models=${MBOIL_CACHE:-$HOME/.cache/mboil_jax}/datasets/models
wsha=$(python3 -c "
import json, sys
for line in open(sys.argv[1]):
    if line.startswith('{') and '\"sha256\"' in line:
        sha = json.loads(line)['sha256']
print(sha)" "$LOG/data_hopper_w.log")
# the shared model's info file names its data; without a checksum, do not wait (each fits its own)
shared_model() { [ -n "$wsha" ] || return 0; until grep -qs "\"data_sha256\": \"$wsha\"" "$models"/*.json; do sleep 5; done; }
( xa table1 --envs hopper --algos alg2_w --seeds 5 > "$LOG/A_alg2w_hopper.log" 2>&1 ) &
( xa table1 --envs hopper --algos alg2_n > "$LOG/A_alg2n_hopper.log" 2>&1 ) &
( shared_model; xa table2 --envs hopper --starts initial expert arbitrary > "$LOG/E_table2.log" 2>&1 ) &
( shared_model; xa horizon --envs hopper > "$LOG/F_horizon.log" 2>&1 ) &
( xa table3 --envs halfcheetah walker2d --algos alg2_expert > "$LOG/G_table3.log" 2>&1 ) &
wait
for t in table1 table2 horizon table3; do python3 "experiments/$t.py" --plan-only > "$LOG/${t}_plan.log" 2>&1; done
echo "done" > "$LOG/.all_done"
