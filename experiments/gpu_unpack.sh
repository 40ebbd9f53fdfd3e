#!/usr/bin/env bash
# Puts what experiments/gpu_pack.sh packed into DEST into this repository: the cell records into
# results/cells/ (a record already there is first moved, with `git mv`, to
# results/cells_collapsed_u/ unless that folder holds one of the same name already), the exported
# policies into results/policies/; the other results stay unpacked in runs/unpacked/results for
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
mkdir -p experiments/results/cells_collapsed_u
for f in "$G"/results/cells/*.json; do
  [ -f "$f" ] || continue; b=$(basename "$f")
  if [ -f "experiments/results/cells/$b" ] && [ ! -f "experiments/results/cells_collapsed_u/$b" ]; then
    git mv "experiments/results/cells/$b" "experiments/results/cells_collapsed_u/$b"
  fi
  cp "$f" "experiments/results/cells/$b"; echo "cell $b"
done
if [ -d "$G/policies" ]; then cp "$G"/policies/*.npz experiments/results/policies/ && ls "$G/policies"; fi
