#!/usr/bin/env bash
# Packs what an unattended pipeline (gpu_penalty_fix.sh, gpu_fit_protocol.sh, gpu_peers.sh)
# has written so far into DEST, every 20 s, for SECONDS_LEFT seconds or until its stages.txt
# says "done": results.tgz (WORK_DIR/results without the policies, and WORK_DIR/logs) and
# policies_<env>.tar (the exported policies of that task's cells, so each archive stays small) and,
# where gpu_run_all.sh stopped groups before they finished, resume_run_all.tgz.partNN (their
# directories, in parts; likewise resume_advil_rollouts.tgz.partNN, the advil rollout-count runs
# stopped at their budget) and resume_tune.tgz.partNN (tune_alg2.py sweeps stopped before they
# finished, not those whose record has landed: their folders and curves, laid out as WORK_DIR/results; TUNE_PACK, a name pattern such
# as 'tune_penalty_hopper*', packs only those, about 28 MB each) and, where the pipeline ran with CACHE_OUT=1, cache_models.tgz.partNN (the
# host's fits of whole datasets, experiments/cache_pack.py, packed again when the cache changes).
# Each archive is written beside and renamed, so one cut off mid-copy leaves the last complete
# one. `experiments/gpu_unpack.sh DEST` puts them into the repository.
#   bash experiments/gpu_pack.sh WORK_DIR DEST SECONDS_LEFT
set -u
W=${1:?usage: gpu_pack.sh WORK_DIR DEST SECONDS_LEFT}; D=${2:?usage: gpu_pack.sh WORK_DIR DEST SECONDS_LEFT}
end=$(( $(date +%s) + ${3:?usage: gpu_pack.sh WORK_DIR DEST SECONDS_LEFT} ))
mkdir -p "$D"
# in_parts FILE NAME: FILE as DEST/NAME.partNN, in parts of PART_SIZE (split -b; default 15m) so that
# each file stays small, again only when FILE changed; gpu_unpack.sh joins them
in_parts() {
  local sha; sha=$(sha256sum < "$1" | cut -c1-16)
  [ -f "$D/$2.part00" ] && [ "$(cat "$1.packed" 2>/dev/null)" = "$sha" ] && return 0
  rm -f "$D/$2".part*
  split -b "${PART_SIZE:-15m}" -d "$1" "$D/$2.part" && echo "$sha" > "$1.packed"
}
pack() {
  [ -d "$W/results" ] || return 0
  tar czf "$D/.results.tmp" --exclude=results/policies --exclude='*.partial_std*/*' -C "$W" results logs 2>/dev/null \
    && mv -f "$D/.results.tmp" "$D/results.tgz"
  local sweeps s; sweeps=$(cd "$W" && find results -type d -name "${TUNE_PACK:-*}.partial_std*" -prune 2>/dev/null | sort)
  # a sweep whose record has landed (RECORD.json beside RECORD.partial_stdS) finished: nothing to resume
  sweeps=$(for s in $sweeps; do [ -f "$W/${s%.partial_std*}.json" ] || echo "$s"; done)
  if [ -n "$sweeps" ]; then  # tune_alg2.py sweeps stopped before they finished: their models, checkpoints, curves
    # packed again only when a file in them changed (about 28 MB a sweep)
    local files; files="$sweeps $(cd "$W" && for s in $sweeps; do ls "$s.json" 2>/dev/null; done)"  # and their curves
    # shellcheck disable=SC2086  # a word list
    sig=$(cd "$W" && find $files -type f -printf '%p %s %T@\n' | sort | sha256sum | cut -c1-16)
    if [ "$sig" != "$(cat "$W/resume_tune.sig" 2>/dev/null)" ] || [ ! -f "$D/resume_tune.tgz.part00" ]; then
      # shellcheck disable=SC2086
      (cd "$W" && tar czf resume_tune.tmp $files) \
        && mv -f "$W/resume_tune.tmp" "$W/resume_tune.tgz" && in_parts "$W/resume_tune.tgz" resume_tune.tgz \
        && echo "$sig" > "$W/resume_tune.sig"
    fi
  fi
  for f in "$W"/resume/*.tgz; do  # run_all.tgz (gpu_run_all.sh), advil_rollouts.tgz (advil_arms): stopped runs
    [ -f "$f" ] && in_parts "$f" "resume_$(basename "$f")"
  done
  if [ -f "$W/cache_out" ]; then  # the cache's fits of whole datasets, packed again when the cache changes
    cache=$(cat "$W/cache_out"); sig=$(ls "$cache"/datasets/models/*.json 2>/dev/null | sha256sum | cut -c1-16)
    mkdir -p "$W/cache"
    if [ "$sig" != "$(cat "$W/cache/listing.sig" 2>/dev/null)" ] \
        && python3 "$(dirname "$0")/cache_pack.py" "$cache" "$W/cache/models.tgz" > "$W/cache/packed.txt"; then
      echo "$sig" > "$W/cache/listing.sig"
    fi
    [ -f "$W/cache/models.tgz" ] && in_parts "$W/cache/models.tgz" cache_models.tgz
  fi
  for e in hopper walker2d halfcheetah; do
    fs=$(cd "$W/results/policies" 2>/dev/null && ls "$e"-* 2>/dev/null)
    [ -n "$fs" ] && tar cf "$D/.pol.tmp" -C "$W/results/policies" $fs && mv -f "$D/.pol.tmp" "$D/policies_$e.tar"
  done
  return 0
}
while [ "$(date +%s)" -lt "$end" ]; do
  pack; grep -q ": done" "$W/logs/stages.txt" 2>/dev/null && break; sleep 20
done
pack; rm -f "$D/.results.tmp" "$D/.pol.tmp"
cat "$W/logs/stages.txt" 2>/dev/null; tail -n 4 "$W"/logs/*.log 2>/dev/null | tail -n 50
ls -la "$D"
