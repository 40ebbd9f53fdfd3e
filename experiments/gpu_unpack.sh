#!/usr/bin/env bash
# Puts what experiments/gpu_pack.sh packed into DEST into this repository: the cell records into
# results/cells/ (a record already there is first moved, with `git mv`, to results/cells_stale/ if
# the run set it aside as stale, replacing one set aside there before, else to
# results/cells_collapsed_u/, unless that folder holds one of the same name already; a record
# byte-equal to the committed one is skipped), the exported
# policies into results/policies/, new ablation records into results/cells_ablation/, the cells' diagnose reports (json) into
# results/diagnose/<cell>/; the other results stay unpacked in runs/unpacked/results for
# the scripts that read them (e.g. finetune_expert.json for protocol.py). Then rebuild the
# tables: `python experiments/table1.py --plan-only`, `python experiments/protocol.py`.
#   bash experiments/gpu_unpack.sh DEST
set -u
F=${1:?usage: gpu_unpack.sh DEST}
[ -f "$F/results.tgz" ] || { echo "gpu_unpack: $F/results.tgz does not exist" >&2; exit 2; }
cd "$(dirname "$0")/.." || exit 2
G=runs/unpacked; rm -rf "$G"; mkdir -p "$G"
tar xzf "$F/results.tgz" -C "$G" || { echo "gpu_unpack: $F/results.tgz is not a readable archive" >&2; exit 2; }
for t in "$F"/policies_*.tar; do [ -f "$t" ] && mkdir -p "$G/policies" && tar xf "$t" -C "$G/policies"; done
cat "$G/logs/stages.txt" 2>/dev/null
# a record the run set aside as stale (run_all.py --run: its results/cells_stale/reasons.json names
# it) goes to results/cells_stale/ with its reasons; any other replaced record to cells_collapsed_u/
# (the records run before the fixed log-variance bounds), each with its diagnose folder; a record equal to the committed one
# (a pipeline carries the committed records in its copy of the repository) is not a re-run
STALE_NAMES=$(python3 -c "import json, sys; print(' '.join(json.load(open(sys.argv[1]))))" \
  "$G/results/cells_stale/reasons.json" 2>/dev/null)
# a committed record about to be replaced that is another cell's run at that cell's lambda (the
# horizon study's penalty cell, say) moves to that cell first, with its policy and diagnose files
# (run_all.py --rehome; the run did the same in its copy, so that cell's record then comes back equal)
for f in "$G"/results/cells/*.json; do
  [ -f "$f" ] || continue; b=$(basename "$f"); here="experiments/results/cells/$b"
  if [ -f "$here" ] && ! cmp -s "$f" "$here"; then
    other=$(python3 experiments/run_all.py --rehome "${b%.json}" --git) || exit 2
    [ -n "$other" ] && echo "cell ${b%.json}: its record moved to $other, the cell whose run it is"
  fi
done
for f in "$G"/results/cells/*.json; do
  [ -f "$f" ] || continue; b=$(basename "$f"); here="experiments/results/cells/$b"
  if [ -f "$here" ] && cmp -s "$f" "$here"; then continue; fi
  case " $STALE_NAMES " in *" ${b%.json} "*) away=cells_stale;; *) away=cells_collapsed_u;; esac
  mkdir -p "experiments/results/$away"
  # the replaced record goes away: to cells_stale/ always (one set aside before is in git), to
  # cells_collapsed_u/ only while that folder has none of the name (it keeps the collapsed-U runs)
  moved=
  if [ -f "$here" ] && { [ "$away" = cells_stale ] || [ ! -f "experiments/results/$away/$b" ]; }; then
    git mv -f "$here" "experiments/results/$away/$b" 2>/dev/null || mv -f "$here" "experiments/results/$away/$b"
    moved=1
  fi
  # the replaced record's diagnose measured its run, not the new one: it goes with that record, or
  # out of the tree where the record did not move (a new diagnose, if the run brought one, is copied below)
  diag="experiments/results/diagnose/${b%.json}"
  if [ -z "$moved" ] && [ -f "$here" ] && [ -d "$diag" ]; then
    git rm -rq "$diag" 2>/dev/null || rm -rf "$diag"
  elif [ -n "$moved" ] && [ -d "$diag" ]; then
    mkdir -p "experiments/results/$away/diagnose"; rm -rf "experiments/results/$away/diagnose/${b%.json}"
    git mv "$diag" "experiments/results/$away/diagnose/" 2>/dev/null || mv "$diag" "experiments/results/$away/diagnose/"
  fi
  cp "$f" "$here"; echo "cell $b${moved:+ (the record it replaced went to $away/)}"
done
for f in "$G"/results/cells_ablation/*.json; do  # ablation records (run_all.py --ablation): new ones only
  [ -f "$f" ] || continue; here="experiments/results/cells_ablation/$(basename "$f")"
  if [ -f "$here" ] && cmp -s "$f" "$here"; then continue; fi
  [ -f "$here" ] && { echo "gpu_unpack: $here exists and differs; kept it, the new one is in $f" >&2; continue; }
  mkdir -p experiments/results/cells_ablation; cp "$f" "$here"; echo "ablation $(basename "$f")"
done
for d in "$G"/results/diagnose/*/; do  # diagnose reports of the cells (gpu_run_all.sh RUN_DIAGNOSE), json only
  [ -d "$d" ] || continue; c=$(basename "$d"); mkdir -p "experiments/results/diagnose/$c"
  cp "$d"/*.json "experiments/results/diagnose/$c/" 2>/dev/null && echo "diagnose $c"
done
if [ -n "$STALE_NAMES" ]; then
  python3 - "$G/results/cells_stale/reasons.json" experiments/results/cells_stale/reasons.json <<'PY'
import json, os, sys
from mboil_jax.util.io import atomic_write_json
new, path = json.load(open(sys.argv[1])), sys.argv[2]
known = json.load(open(path)) if os.path.exists(path) else {}
atomic_write_json(path, {**known, **new})
PY
fi
# joined NAME PATH: DEST/NAME.partNN (gpu_pack.sh's in_parts) joined into PATH, checked as a readable
# archive first; 1 where there are no parts
joined() {
  ls "$F/$1".part* >/dev/null 2>&1 || return 1
  mkdir -p "$(dirname "$2")" && cat "$F/$1".part* > "$2.tmp" && tar tzf "$2.tmp" > /dev/null && mv -f "$2.tmp" "$2" \
    || { rm -f "$2.tmp"; echo "gpu_unpack: the parts $F/$1.part* do not join into a readable archive" >&2; exit 2; }
}
if joined resume_tune.tgz runs/resume/tune.tgz; then  # tune_alg2.py sweeps stopped before they finished
  echo "resume: runs/resume/tune.tgz ($(du -h runs/resume/tune.tgz | cut -f1)); the next gpu_protocol_rows.sh run continues them with TUNE_RESUME_IN=runs/resume/tune.tgz"
fi
if joined resume_run_all.tgz runs/resume/run_all.tgz; then  # groups stopped before they finished (PARTIAL=1)
  echo "resume: runs/resume/run_all.tgz ($(du -h runs/resume/run_all.tgz | cut -f1)); the next gpu_run_all.sh run continues them with RESUME_IN=runs/resume/run_all.tgz"
fi
if joined resume_advil_rollouts.tgz runs/resume/advil_rollouts.tgz; then  # advil rollout-count runs stopped at their budget
  echo "resume: runs/resume/advil_rollouts.tgz ($(du -h runs/resume/advil_rollouts.tgz | cut -f1)); the next gpu_advil_rollouts.sh or gpu_protocol_rows.sh ROWS=advil run continues them with ADVIL_RESUME_IN=runs/resume/advil_rollouts.tgz"
fi
if joined cache_models.tgz runs/cache_models.tgz; then  # fitted models (CACHE_OUT=1)
  mkdir -p runs/cache_in && tar xzf runs/cache_models.tgz -C runs/cache_in && rm -f runs/cache_models.tgz
  echo "models: $(ls runs/cache_in/datasets/models/*.json | wc -l) fits in runs/cache_in; the next pipeline loads them with CACHE_IN=runs/cache_in"
fi
if [ -d "$G/policies" ]; then cp "$G"/policies/*.npz experiments/results/policies/ && ls "$G/policies"; fi
