#!/usr/bin/env bash
# Copies what the core set has finished so far into DEST, every 15 s, for SECONDS_LEFT
# seconds or until the set is done: results.tar.gz (recorded cells, figure1 records, logs)
# and policies_<env>-<algo>-<behaviour>.tar (experiments/export_policies.py: final and BC
# actors of every finished cell).
# Each archive is written beside and renamed, so a copy stopped at its limit still
# holds the last complete pair.
#   bash experiments/gpu_collect.sh SECONDS_LEFT [WORKDIR] [DEST]   (DEST default: LOG/collected)
set -u
left=${1:?seconds}; work=${2:-$PWD}; LOG=${LOG:-/tmp/core}; DEST=${3:-$LOG/collected}; mkdir -p "$DEST"
end=$(( $(date +%s) + left ))
pack() {
  (cd "$work" && tar czf "$DEST/.results.tmp" experiments/results/cells experiments/results/figure1* runs/figure1/*/summary.json -C "$LOG" --exclude=./policies . 2>/dev/null
   mv -f "$DEST/.results.tmp" "$DEST/results.tar.gz"
   # policies of Table 1 / Table 3 cells and the Figure 1 runs (other studies' cells keep
   # only their records, so the archives stay few)
   dirs=$(for s in runs/table1/*/summary.json runs/figure1/*/summary.json; do [ -f "$s" ] && dirname "$s"; done)
   [ -n "$dirs" ] && JAX_PLATFORMS=cpu python3 experiments/export_policies.py "$LOG/policies" $dirs > /dev/null 2>&1
   # one archive per (env, algo, behaviour), so that each stays small
   # (a Figure 1 run's file, <env>-alg2-w-e3.npz, groups under its own name)
   for g in $(ls "$LOG/policies" 2>/dev/null | sed -E 's/\.npz$//; s/-e[0-9]+-.*//; s/-e[0-9]+$//' | sort -u); do
     tar cf "$DEST/.pol.tmp" -C "$LOG/policies" $(cd "$LOG/policies" && ls "$g"-e*.npz) && mv -f "$DEST/.pol.tmp" "$DEST/policies_$g.tar"
   done)
}
# CKPT="glob of run directories" (e.g. CKPT='runs/table1/hopper-advil-*'): also return those
# directories with only their latest checkpoint, as ckpt.tar.gz.NN parts of at most 15 MiB,
# so that an unfinished batch can continue on a later machine (`cat ckpt.tar.gz.* | tar xz`
# in the repository root, carry the directories, the experiment script resumes them)
ckpt() {
  [ -n "${CKPT:-}" ] || return 0
  (cd "$work" || exit 0
   dirs=$(for d in $CKPT; do [ -d "$d" ] && echo "$d"; done); [ -n "$dirs" ] || exit 0
   ex=()
   for d in $dirs; do
     [ -d "$d/checkpoints" ] || continue
     last=$(ls "$d/checkpoints" | grep -E '^[0-9]+$' | sort -n | tail -n 1)
     for s in $(ls "$d/checkpoints" | grep -E '^[0-9]+$'); do [ "$s" = "$last" ] || ex+=(--exclude="$d/checkpoints/$s"); done
   done
   rm -f "$DEST"/.ckpt.part.*
   tar czf - "${ex[@]}" --exclude='*/models' --exclude='*orbax-checkpoint-tmp*' $dirs 2>/dev/null | split -b 15M -d - "$DEST/.ckpt.part."
   rm -f "$DEST"/ckpt.tar.gz.*
   for f in "$DEST"/.ckpt.part.*; do mv -f "$f" "$DEST/ckpt.tar.gz.${f##*.}"; done)
}
while [ "$(date +%s)" -lt "$end" ]; do
  pack
  [ -f "$LOG/.all_done" ] && break
  sleep 15
done
pack
ckpt
ls -la "$DEST"; tail -n 3 "$LOG"/*.log 2>/dev/null | tail -n 60
