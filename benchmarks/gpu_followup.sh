#!/usr/bin/env bash
# Follow-up GPU measurements in one run (same conventions as gpu_bench.sh):
# 1. MJX throughput at batch 32768 (hopper also 4096) with Gymnasium's line-search cap (50)
#    and the library's default cap; 2. the 32-seed epoch with its parts vmapped over 32
#    seeds, profiler traces of the epoch and of the rollout and PPO update alone, and the
#    optimised HLO (to attribute kernels to ops).
#   bash benchmarks/gpu_followup.sh [SECONDS] [LS_CAPS...]
set -u
cd "$(dirname "$0")/.."
budget=${1:-560}; shift || true
caps=${*:-50}
LOG=${LOG:-/tmp/bench}
mkdir -p "$LOG"
export PYTHONUNBUFFERED=1
. benchmarks/gpu_steps.sh
nvidia-smi -L > "$LOG/gpu.txt" 2>&1
step bench_envs_ls 200 python3 benchmarks/envs_throughput.py --gpu --envs hopper --batches 32768 --steps 100 --ls-iterations $caps
step bench_envs_ls_all 120 python3 benchmarks/envs_throughput.py --gpu --envs walker2d halfcheetah --batches 32768 --steps 100
saved_flags=${XLA_FLAGS:-}
export XLA_FLAGS="$saved_flags --xla_dump_to=$LOG/hlo --xla_dump_hlo_module_re=run_chunk"
step bench_epoch32 240 python3 benchmarks/epoch_time.py --seeds 32 --parts-seeds 32 --precision highest --skip-reference --skip-vmapped --trace "$LOG/trace"
export XLA_FLAGS="$saved_flags"
[ -d "$LOG/trace/32_seeds" ] && python3 benchmarks/trace_summary.py "$LOG/trace/32_seeds" --top 60 > "$LOG/trace_summary_32_seeds.txt" 2>&1
[ -f "$LOG/trace/32_seeds/perfetto_trace.json.gz" ] && cp "$LOG/trace/32_seeds/perfetto_trace.json.gz" "$LOG/perfetto_32_seeds.json.gz"
for part in rollout ppo; do
  d="$LOG/trace/parts_32_seeds/$part"
  [ -d "$d" ] && python3 benchmarks/trace_summary.py "$d" --top 60 > "$LOG/trace_summary_32_seeds_$part.txt" 2>&1
done
f=$(ls -S "$LOG"/hlo/*run_chunk*after_optimizations.txt 2>/dev/null | head -1); [ -n "$f" ] && gzip -c "$f" > "$LOG/hlo_32_seeds_after_optimizations.txt.gz"
pack
cat "$LOG/steps.log"
