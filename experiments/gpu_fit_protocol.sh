#!/usr/bin/env bash
# The model-fit protocol change on one GPU, unattended: T_l fitted the way every GPU cell before
# the change ran it (--model-max-epochs 30 --model-finetune-epochs 3) and to the paper preset's
# early stopping (max 200 epochs, patience 5; fine-tune 10), on hopper and walker2d (`w` data,
# 3 sampled-action expert trajectories, tuning seeds 10-12, pooled and stratified fine-tunes),
# measured by experiments/finetune_expert.py (one-step error on held-out expert episodes and on
# behaviour transitions). Datasets are built on the host's CPU cores first; the four fits
# (task x setting) then run as concurrent processes, each in its own copy of the repository
# (finetune_expert.py merges into one results file), and their records are merged into
# OUT_DIR/results/finetune_expert.{json,md}; `python experiments/protocol.py` then gives the rows.
# FIT_ENVS (default "hopper walker2d") picks the tasks, FIT_FRACS (default "0 0.1") the fractions.
# Then, while the budget left covers SCORE_MIN_S (default 420), the alg2 score with each fit:
# tune_alg2.py on the same seeds, data and (cached) models, paper preset, SCORE_EPOCHS epochs
# (default 1000), each task's recorded lambda (penalty_selection.json, aleatoric, model step
# sample), policy std 0.3, one process per task x setting, records in
# OUT_DIR/results/fit_score/ENV_{capped,early}.json (experiments/results/fit_score/ for
# `python experiments/protocol.py`). SCORE_EPOCHS=0 skips it.
#   bash experiments/gpu_fit_protocol.sh OUT_DIR BUDGET_S
set -u
. "$(dirname "$0")/gpu_pipeline.sh" gpu_fit_protocol.sh "$@"
ENVS="${FIT_ENVS:-hopper walker2d}"; FRACS="${FIT_FRACS:-0 0.1}"
task_datasets "$ENVS" expert w "w --size 56000 --seed 1"
stage "fits (budget left $(left) s)"
for e in $ENVS; do
  for s in capped early; do
    rm -rf "../repo_${e}_$s"; cp -r . "../repo_${e}_$s"
    args=""; [ "$s" = capped ] && args="--model-max-epochs 30 --model-finetune-epochs 3"
    ( cd "../repo_${e}_$s" && rm -f experiments/results/finetune_expert.json \
        && python3 experiments/finetune_expert.py --envs "$e" --fracs $FRACS $args > "$LOG/fit_${e}_$s.log" 2>&1
      stage "fit $e $s: exit $?" ) &
  done
done
wait
python3 - "$R" "$DIR" $ENVS <<'PY'
import json, os, sys
sys.path.insert(0, "experiments")
from finetune_expert import markdown
from mboil_jax.util.io import atomic_write_json, atomic_write_text
out, root, envs = sys.argv[1], sys.argv[2], sys.argv[3:]
merged = []
for e in envs:
    for s in ("capped", "early"):
        p = os.path.join(root, f"repo_{e}_{s}", "experiments", "results", "finetune_expert.json")
        if os.path.exists(p):
            merged += json.load(open(p))
atomic_write_json(os.path.join(out, "finetune_expert.json"), merged)
atomic_write_text(os.path.join(out, "finetune_expert.md"), markdown(merged))
print(len(merged), "records")
PY
if [ "${SCORE_EPOCHS:-1000}" -gt 0 ] && [ "$(left)" -ge "${SCORE_MIN_S:-420}" ]; then
  stage "alg2 score with each fit (budget left $(left) s)"
  mkdir -p "$R/fit_score"
  for e in $ENVS; do
    lam=$(python3 -c "import json, sys; print(json.load(open('experiments/results/penalty_selection.json'))['lambda'][sys.argv[1] + '/aleatoric/sample/quick']['choice'])" "$e")
    for s in capped early; do
      args=""; [ "$s" = capped ] && args="--model-max-epochs 30 --model-finetune-epochs 3"
      ( cd "../repo_${e}_$s" && python3 experiments/tune_alg2.py --env "$e" --preset paper --epochs "${SCORE_EPOCHS:-1000}" \
          --eval-every 100 --penalty-coefs "$lam" --policy-stds 0.3 --model-finetune-lanes $args \
          --out "$R/fit_score/${e}_$s.json" > "$LOG/score_${e}_$s.log" 2>&1
        stage "score $e $s (lambda $lam): exit $?" ) &
    done
  done
  wait
else
  stage "alg2 score skipped (SCORE_EPOCHS=${SCORE_EPOCHS:-1000}, budget left $(left) s)"
fi
stage "done"
