#!/usr/bin/env bash
# The GPU benchmark set of issues 2, 4 and 5 in one run, each script alone on the GPU, in
# order of importance, each under its own time limit so that a run stopped at its limit
# still leaves what finished: epoch_time (1 / 8 / 32 seeds, matmul precision
# `highest`, profiler traces of the 1-seed and 32-seed chunks), dynamics_rollout,
# envs_throughput --gpu (MJX at batch 4096 and 32768, all three tasks). Everything lands
# in one archive, PACK_DIR/bench.tgz (default PACK_DIR: the log folder LOG), rewritten after
# each step.
#   bash benchmarks/gpu_bench.sh [SECONDS]     (default 560: the whole time budget)
set -u
cd "$(dirname "$0")/.."
budget=${1:-560}
LOG=${LOG:-/tmp/bench}
mkdir -p "$LOG"
export PYTHONUNBUFFERED=1
. benchmarks/gpu_steps.sh
nvidia-smi -L > "$LOG/gpu.txt" 2>&1
step bench_epoch 420 python3 benchmarks/epoch_time.py --seeds 1 8 32 --precision highest --skip-reference --skip-vmapped --trace "$LOG/trace"
for v in plain 32_seeds; do
  [ -d "$LOG/trace/$v" ] && python3 benchmarks/trace_summary.py "$LOG/trace/$v" --top 40 > "$LOG/trace_summary_$v.txt" 2>&1
done
pack
step bench_rollout 60 python3 benchmarks/dynamics_rollout.py
step bench_envs 300 python3 benchmarks/envs_throughput.py --gpu --steps 100
cat "$LOG/steps.log"
