#!/usr/bin/env bash
# The 32-seed epoch on one GPU in one run (same conventions as gpu_bench.sh):
# first the matmul rate at the epoch's shapes per precision (gemm_rate.py), then
# with TRACE=1 a profiler trace of the epoch and of its rollout and PPO parts at matmul
# precision `highest` (summed per kernel by trace_summary.py), then the 1- and 32-seed epoch
# under each named matmul precision (a level or a jax.lax.DotAlgorithmPreset name).
#   TRACE=1 bash benchmarks/gpu_epoch32.sh [SECONDS] [PRECISIONS...]
set -u
cd "$(dirname "$0")/.."
budget=${1:-560}; shift || true
precisions=${*:-highest}
LOG=${LOG:-/tmp/bench}
mkdir -p "$LOG"
export PYTHONUNBUFFERED=1
. benchmarks/gpu_steps.sh
nvidia-smi -L > "$LOG/gpu.txt" 2>&1
step gemm_rate 60 python3 benchmarks/gemm_rate.py --precisions highest TF32_TF32_F32_X3 BF16_BF16_F32_X6 BF16_BF16_F32_X9
if [ "${TRACE:-0}" = 1 ]; then
  step epoch32_trace 200 python3 benchmarks/epoch_time.py --seeds 32 --parts-seeds 32 --precision highest --skip-reference --skip-vmapped --trace "$LOG/trace"
  for d in 32_seeds parts_32_seeds/rollout parts_32_seeds/ppo; do
    [ -d "$LOG/trace/$d" ] && python3 benchmarks/trace_summary.py "$LOG/trace/$d" --top 60 > "$LOG/trace_summary_${d//\//_}.txt" 2>&1
  done
  pack
fi
for p in $precisions; do
  step "epoch_$p" 150 python3 benchmarks/epoch_time.py --seeds 1 32 --parts-seeds 32 --precision "$p" --skip-reference --skip-vmapped
done
cat "$LOG/steps.log"
