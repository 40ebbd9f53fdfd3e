#!/usr/bin/env bash
# Copies what the core set has finished so far into $OUT, every 15 s, for SECONDS_LEFT
# seconds or until the set is done: results.tar.gz (recorded cells, figure1 records, logs)
# and policies_<env>-<algo>-<behaviour>.tar (experiments/export_policies.py: final and BC
# actors of every finished cell).
# Each archive is written beside and renamed, so a call stopped at its limit still
# returns the last complete pair.
#   bash experiments/device_collect.sh SECONDS_LEFT [WORKDIR]
set -u
left=${1:?seconds}; work=${2:-$PWD}; LOG=${LOG:-/tmp/core}
end=$(( $(date +%s) + left ))
pack() {
  (cd "$work" && tar czf "$OUT/.results.tmp" experiments/results/cells experiments/results/figure1* runs/figure1/*/summary.json -C "$LOG" --exclude=./policies . 2>/dev/null
   mv -f "$OUT/.results.tmp" "$OUT/results.tar.gz"
   # policies of Table 1 / Table 3 cells and the Figure 1 runs (other studies' cells keep
   # only their records: eight returned files at most)
   dirs=$(for s in runs/table1/*/summary.json runs/figure1/*/summary.json; do [ -f "$s" ] && dirname "$s"; done)
   [ -n "$dirs" ] && JAX_PLATFORMS=cpu python3 experiments/export_policies.py "$LOG/policies" $dirs > /dev/null 2>&1
   # one archive per (env, algo, behaviour): each stays under the 16 MiB a returned file may hold
   # (a Figure 1 run's file, <env>-alg2-w-e3.npz, groups under its own name)
   for g in $(ls "$LOG/policies" 2>/dev/null | sed -E 's/\.npz$//; s/-e[0-9]+-.*//; s/-e[0-9]+$//' | sort -u); do
     tar cf "$OUT/.pol.tmp" -C "$LOG/policies" $(cd "$LOG/policies" && ls "$g"-e*.npz) && mv -f "$OUT/.pol.tmp" "$OUT/policies_$g.tar"
   done)
}
while [ "$(date +%s)" -lt "$end" ]; do
  pack
  [ -f "$LOG/.all_done" ] && break
  sleep 15
done
pack
ls -la "$OUT"; tail -n 3 "$LOG"/*.log 2>/dev/null | tail -n 60
