#!/usr/bin/env bash
# Packs what an unattended pipeline (gpu_penalty_fix.sh, gpu_fit_protocol.sh, gpu_peers.sh)
# has written so far into DEST, every 20 s, for SECONDS_LEFT seconds or until its stages.txt
# says "done": results.tgz (WORK_DIR/results without the policies, and WORK_DIR/logs) and
# policies_<env>.tar (the exported policies of that task's cells, so each archive stays small) and,
# where gpu_run_all.sh stopped groups before they finished, resume_run_all.tgz.partNN (their
# directories, in parts) and, where the pipeline ran with CACHE_OUT=1, cache_models.tgz.partNN (the
# host's fits of whole datasets, experiments/cache_pack.py, packed again when the cache changes).
# Each archive is written beside and renamed, so one cut off mid-copy leaves the last complete
# one. `experiments/gpu_unpack.sh DEST` puts them into the repository.
#   bash experiments/gpu_pack.sh WORK_DIR DEST SECONDS_LEFT
set -u
W=${1:?usage: gpu_pack.sh WORK_DIR DEST SECONDS_LEFT}; D=${2:?usage: gpu_pack.sh WORK_DIR DEST SECONDS_LEFT}
end=$(( $(date +%s) + ${3:?usage: gpu_pack.sh WORK_DIR DEST SECONDS_LEFT} ))
mkdir -p "$D"
pack() {
  [ -d "$W/results" ] || return 0
  tar czf "$D/.results.tmp" --exclude=results/policies -C "$W" results logs 2>/dev/null && mv -f "$D/.results.tmp" "$D/results.tgz"
  if [ -f "$W/resume/run_all.tgz" ]; then
    # in parts of PART_SIZE (split -b; default 15m) so that each file stays small; gpu_unpack.sh joins them
    sha=$(sha256sum < "$W/resume/run_all.tgz" | cut -c1-16)
    if [ ! -f "$D/resume_run_all.tgz.part00" ] || [ "$(cat "$W/resume/packed.sha" 2>/dev/null)" != "$sha" ]; then
      rm -f "$D"/resume_run_all.tgz.part*
      split -b "${PART_SIZE:-15m}" -d "$W/resume/run_all.tgz" "$D/resume_run_all.tgz.part" && echo "$sha" > "$W/resume/packed.sha"
    fi
  fi
  if [ -f "$W/cache_out" ]; then
    cache=$(cat "$W/cache_out"); sig=$(ls "$cache"/datasets/models/*.json 2>/dev/null | sha256sum | cut -c1-16)
    if [ "$sig" != "$(cat "$W/cache/packed.sig" 2>/dev/null)" ]; then
      mkdir -p "$W/cache"
      if python3 "$(dirname "$0")/cache_pack.py" "$cache" "$W/cache/models.tgz" > "$W/cache/packed.txt" \
          && [ -f "$W/cache/models.tgz" ]; then
        rm -f "$D"/cache_models.tgz.part*
        split -b "${PART_SIZE:-15m}" -d "$W/cache/models.tgz" "$D/cache_models.tgz.part" && echo "$sig" > "$W/cache/packed.sig"
      fi
    fi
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
