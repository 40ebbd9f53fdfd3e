#!/usr/bin/env bash
# Copies a carried cache folder (laid out like ~/.cache/mboil_jax) into this host's cache, keeping
# the files already there. Several pipelines may start at once with the same CACHE_IN: the copy
# runs under a lock on the cache, each file lands whole (written beside, then renamed), and a file
# already present, or brought by the other pipeline, is skipped rather than an error.
#   bash experiments/cache_in.sh CACHE_IN CACHE
set -u
SRC=${1:?usage: cache_in.sh CACHE_IN CACHE}; DST=${2:?usage: cache_in.sh CACHE_IN CACHE}
[ -d "$SRC" ] || { echo "cache_in.sh: CACHE_IN=$SRC is not a folder" >&2; exit 2; }
mkdir -p "$DST" || exit 2
if command -v flock > /dev/null; then  # without flock the copy below is still safe: each file lands whole
  exec 9> "$DST/.cache_in_lock"
  flock 9 || exit 2
fi
( cd "$SRC" && find . -type f ) | while IFS= read -r f; do
  [ -e "$DST/$f" ] && continue
  mkdir -p "$(dirname "$DST/$f")" && cp -p "$SRC/$f" "$DST/$f.cache_in.$$" && mv "$DST/$f.cache_in.$$" "$DST/$f" || exit 2
done
