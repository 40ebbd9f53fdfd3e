"""The protocol changes, one row each, with their before / after numbers on hopper and walker2d.

Reads the result files each change was measured in (no training here) and writes
experiments/results/protocol.{md,json}. Every row names its source file and that file's
command, commit, hardware and wall time; a change whose measurement has not run yet is a
row marked ``pending`` with the command that produces it.

* demonstrations: BC on sampled (the SAC demonstrator's own actions, the default) vs
  deterministic expert actions (``bc_demos.json``; tuning seeds 10-12 and all 20 seeds);
* normalisation: the same BC returns normalised by the manifest's expert, by the mean
  return of the expert dataset the demonstrations come from (the default), and by D4RL's
  references (``bc_demos.json``);
* fine-tune: pooled vs stratified (``finetune_expert.json``, tuning seeds 10-12);
* training length: 1000 vs 2000 epochs (``training_length.json``);
* model fits to early stopping: the one-step error of T_l fitted with the GPU cells' old
  ``--model-max-epochs 30 --model-finetune-epochs 3`` vs the paper preset's early stopping
  (``finetune_expert.json``, both settings; tuning seeds 10-12), and the alg2 score with each
  (``fit_score/*.json``, tune_alg2.py records; tuning seeds 10-12); the paper preset's pair of
  both: pending (a GPU job) until its records land;
* adversarial IL rollouts: 1000 vs 5000 rollouts per epoch (``advil_rollouts.json``,
  summarise_runs.py rows of trainer runs on tuning seeds 10-12); pending at the paper
  preset's length until that pair lands.

    python experiments/protocol.py
"""

from __future__ import annotations

import glob
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from common import RESULTS  # noqa: E402

ENVS = ("hopper", "walker2d")
TUNING_SEEDS = (10, 11, 12)


def load(name: str):
    path = os.path.join(RESULTS, name)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def load_dir(name: str) -> list[dict]:
    """Every JSON record under experiments/results/<name>/, in file-name order."""
    path = os.path.join(RESULTS, name)
    names = sorted(f for f in os.listdir(path) if f.endswith(".json")) if os.path.isdir(path) else []
    out = []
    for f in names:
        with open(os.path.join(path, f)) as fh:
            out.append({**json.load(fh), "file": f"{name}/{f}"})
    return out


def prov(rec: dict, source: str) -> dict:
    return {"source": source, **{k: rec.get(k) for k in ("command", "commit", "device", "wall_s")}}


def cli_args(model_args: dict) -> str:
    """``{"model_max_epochs": 30}`` -> ``"--model-max-epochs 30"``"""
    return " ".join(f"--{k.replace('_', '-')} {v}" for k, v in model_args.items())


def paired(before: dict, after: dict, seeds, bc) -> dict:
    """``tuning_seeds`` of a before / after pair: ``before`` / ``after`` map seed -> score; the
    means over ``seeds``, the per-seed differences after - before, and the mean of ``bc``."""
    return {"before": float(np.mean([before[s] for s in seeds])), "after": float(np.mean([after[s] for s in seeds])),
            "paired_diff": [round(after[s] - before[s], 4) for s in seeds], "seeds": list(seeds),
            "bc": float(np.mean(bc)) if bc else None}


def seed_mean(rec: dict, scale: str, seeds) -> float:
    scores = dict(zip(rec["seeds"], rec["scores"][scale]))
    return float(np.mean([scores[s] for s in seeds]))


def bc_rows(bc: list[dict] | None) -> list[dict]:
    rows = []
    for env in ENVS:
        for n in sorted({r["expert_trajs"] for r in bc or [] if r["env"] == env}):
            kinds = {r["demos"]: r for r in bc if r["env"] == env and r["expert_trajs"] == n
                     and r.get("std_scale", 1.0) == 1.0}
            if set(kinds) != {"sampled", "deterministic"}:
                continue
            before, after = kinds["deterministic"], kinds["sampled"]
            tune = all(s in r["seeds"] for r in (before, after) for s in TUNING_SEEDS)
            rows.append({
                "change": "demonstrations", "env": env, "setting": f"BC, {n} trajectories",
                "before": "deterministic actions", "after": "sampled actions (the demonstrator's own; default)",
                "tuning_seeds": {"before": seed_mean(before, "dataset_expert", TUNING_SEEDS),
                                 "after": seed_mean(after, "dataset_expert", TUNING_SEEDS)} if tune else None,
                "all_seeds": {"before": before["mean"]["dataset_expert"], "after": after["mean"]["dataset_expert"],
                              "seeds": len(after["seeds"])},
                "runs": [prov(before, "bc_demos.json"), prov(after, "bc_demos.json")]})
            rows.append({
                "change": "normalisation", "env": env, "setting": f"BC sampled, {n} trajectories",
                "before": "manifest expert reference", "after": "the demonstrations' dataset mean return (default)",
                "tuning_seeds": {"before": seed_mean(after, "manifest", TUNING_SEEDS),
                                 "after": seed_mean(after, "dataset_expert", TUNING_SEEDS),
                                 "d4rl": seed_mean(after, "d4rl", TUNING_SEEDS)} if tune else None,
                "all_seeds": {"before": after["mean"]["manifest"], "after": after["mean"]["dataset_expert"],
                              "d4rl": after["mean"]["d4rl"], "seeds": len(after["seeds"])},
                "runs": [prov(after, "bc_demos.json")]})
    return rows


def finetune_rows(ft: list[dict] | None) -> list[dict]:
    rows = []
    for rec in ft or []:
        if rec["env"] not in ENVS:
            continue
        by = {r["frac"]: r for r in rec["rows"]}
        if 0.0 not in by:
            continue
        pooled = by[0.0]["error"]["expert_heldout"]["mean"]
        for frac, r in sorted(by.items()):
            if frac == 0.0:
                continue
            ma = cli_args(rec["model_args"]) or "paper preset"
            rows.append({
                "change": "fine-tune", "env": rec["env"],
                "setting": f"T_l, behaviour {rec['behaviour']}, {rec['expert_trajs']} trajectories, model {ma}",
                "before": "pooled fine-tune", "after": f"stratified, expert fraction {frac:g}",
                "metric": "one-step error on held-out expert episodes (state units; lower is better)",
                "tuning_seeds": {"before": pooled, "after": r["error"]["expert_heldout"]["mean"],
                                 "behaviour_before": by[0.0]["error"]["behaviour_heldout"]["mean"],
                                 "behaviour_after": r["error"]["behaviour_heldout"]["mean"]},
                "runs": [prov(rec, "finetune_expert.json")]})
    return rows


CAPPED_FIT = {"model_max_epochs": 30, "model_finetune_epochs": 3}
"""the model settings every GPU cell before the protocol change ran with"""
FIT_CHANGE = "model fits to early stopping"
FIT_SHORT = "model fits to early stopping (shortened epochs)"
STOP_KEYS = ("model_max_epochs", "model_finetune_epochs")
"""the model settings that cap the shared fit and the fine-tunes"""


def rule_text(who: str, shared: dict, fine_tunes: list[dict]) -> str:
    """How the early-stopping rule's fits ended: ``shared`` and each of ``fine_tunes`` are fit
    records (``epochs``, ``stop``); says so when none stopped before its epoch cap."""
    stops = ", ".join(f"{f.get('epochs', '?')} ({f.get('stop', '?')})" for f in fine_tunes) or "?"
    text = (f"{who} early-stopping rule (shared fit {shared.get('epochs', '?')} epochs, {shared.get('stop', '?')}; "
            f"fine-tunes {stops})")
    early = any(f.get("stop") not in (None, "max_epochs") for f in [shared, *fine_tunes])
    return text if early else text + "; no fit stopped early, all ran to their caps"


def fit_rows(ft: list[dict] | None) -> list[dict]:
    """A capped fit vs early stopping on the same data, per env and fine-tune fraction.

    ``before`` caps both fits (``model_max_epochs`` and ``model_finetune_epochs`` set), ``after``
    leaves both to early stopping and shares every other model setting. The pair the old GPU
    cells ran (``CAPPED_FIT`` vs the paper preset) gives ``FIT_CHANGE`` rows; a pair under other
    settings (e.g. the 2-core CPU's shorter epochs) gives ``FIT_SHORT`` rows, which do not retire
    the pending GPU measurement."""
    rows = []
    key = lambda r: (r["env"], r["behaviour"], r["expert_trajs"], r["expert_demos"])  # noqa: E731
    for after in ft or []:
        if after["env"] not in ENVS or any(k in after["model_args"] for k in STOP_KEYS):
            continue
        capped = [r for r in ft if key(r) == key(after) and all(k in r["model_args"] for k in STOP_KEYS)
                  and {k: v for k, v in r["model_args"].items() if k not in STOP_KEYS} == after["model_args"]]
        if not capped:
            continue
        before = next((r for r in capped if r["model_args"] == CAPPED_FIT), capped[-1])
        paper = before["model_args"] == CAPPED_FIT and not after["model_args"]
        model = "" if paper else f", model {cli_args(after['model_args'])}"
        b_by, a_by = ({r["frac"]: r for r in rec["rows"]} for rec in (before, after))
        for frac in sorted(set(b_by) & set(a_by)):
            b, a = b_by[frac], a_by[frac]
            rows.append({
                "change": FIT_CHANGE if paper else FIT_SHORT, "env": after["env"],
                "setting": f"T_l, behaviour {after['behaviour']}, {after['expert_trajs']} trajectories "
                           f"({after['expert_demos']}){model}, fine-tune expert fraction {frac:g}",
                "before": cli_args({k: before["model_args"][k] for k in STOP_KEYS}),
                "after": rule_text("the paper preset's" if paper else "the preset's", a.get("shared_fit") or {},
                                   [p["fit"] for p in a["per_seed"]]),
                "metric": "one-step error on held-out expert episodes (state units; lower is better)",
                "tuning_seeds": {"before": b["error"]["expert_heldout"]["mean"],
                                 "after": a["error"]["expert_heldout"]["mean"],
                                 "behaviour_before": b["error"]["behaviour_heldout"]["mean"],
                                 "behaviour_after": a["error"]["behaviour_heldout"]["mean"]},
                "runs": [prov(before, "finetune_expert.json"), prov(after, "finetune_expert.json")]})
    return rows


SCORE_CHANGE = "model fits to early stopping (alg2 score)"
SCORE_SHORT = "model fits to early stopping (alg2 score, shortened epochs)"
FIT_SCORE_DIR = "fit_score"
"""experiments/results/fit_score/*.json: tune_alg2.py records of the alg2 score with capped and
early-stopped model fits"""


def tune_grid(rec: dict) -> dict:
    """A tune_alg2.py record's final scores by (policy std, lambda, BC weight, seed)."""
    return {(r["policy_std"], r["penalty_coef"], r["bc_coef"], r["seed"]): r["final_score"] for r in rec["runs"]}


def fit_score_rows(tunes: list[dict] | None) -> list[dict]:
    """The alg2 score on tuning seeds with a capped model fit vs the preset's early-stopping rule.

    ``tunes``: tune_alg2.py records. ``before`` caps both fits, ``after`` caps neither, and every
    other setting of the two (task, preset, epochs, grid, seeds, demonstrations, ...) is equal. The
    old GPU cells' pair (``CAPPED_FIT`` vs the paper preset at 1000 epochs or more) gives
    ``SCORE_CHANGE`` rows, which retire the pending GPU entry; any other pair ``SCORE_SHORT``.
    One row per (pair, lambda, BC weight, policy std): the mean final score over the seeds, the
    per-seed paired differences and the seeds' BC score."""
    rows = []
    other = lambda r: {k: v for k, v in r["config"].items() if k not in STOP_KEYS + ("out", "data_dir")}  # noqa: E731
    for after in tunes or []:
        ca = after["config"]
        if ca["env"] not in ENVS or any(ca.get(k) is not None for k in STOP_KEYS):
            continue
        capped = [r for r in tunes if other(r) == other(after) and all(r["config"].get(k) is not None for k in STOP_KEYS)]
        if not capped:
            continue
        before = next((r for r in capped if {k: r["config"][k] for k in STOP_KEYS} == CAPPED_FIT), capped[-1])
        paper = ({k: before["config"][k] for k in STOP_KEYS} == CAPPED_FIT and ca["preset"] == "paper"
                 and ca.get("model_steps_per_epoch") is None and ca["epochs"] >= 1000)
        extra = "" if ca.get("model_steps_per_epoch") is None else f", model --model-steps-per-epoch {ca['model_steps_per_epoch']}"
        fits = after.get("model_fits") or []
        after_text = rule_text("the preset's", (fits[0].get("shared_fit") if fits else None) or {}, fits)
        gb, ga = tune_grid(before), tune_grid(after)
        for std, lam, bcw in sorted({k[:3] for k in ga} & {k[:3] for k in gb}):
            seeds = [s for s in ca["seeds"] if (std, lam, bcw, s) in ga and (std, lam, bcw, s) in gb]
            b = {s: gb[(std, lam, bcw, s)] for s in seeds}
            a = {s: ga[(std, lam, bcw, s)] for s in seeds}
            rows.append({
                "change": SCORE_CHANGE if paper else SCORE_SHORT, "env": ca["env"],
                "setting": f"alg2, behaviour w, {ca['expert_trajs']} trajectories ({ca['expert_demos']}), preset "
                           f"{ca['preset']}, {ca['epochs']} epochs, lambda {lam:g}, BC weight {bcw:g}, policy std {std:g}{extra}",
                "before": cli_args({k: before["config"][k] for k in STOP_KEYS}),
                "after": after_text,
                "metric": "normalised score at the end of training, mean over the tuning seeds",
                "tuning_seeds": paired(b, a, seeds, after["bc_scores"].get(str(std))),
                "runs": [prov(before, before.get("file", FIT_SCORE_DIR)), prov(after, after.get("file", FIT_SCORE_DIR))]})
    return rows


DEMO_CHANGE = "demonstrations (alg2 score)"
DEMO_SHORT = "demonstrations (alg2 score, quick preset)"
DEMO_DIR = "alg2_demos"
"""experiments/results/alg2_demos/*.json: tune_alg2.py records of the alg2 score on deterministic
and on sampled demonstrations, every other setting equal"""


def renormalise(score: float, own: dict, to: dict) -> float:
    """A score normalised by ``own`` references ({"expert", "random"}) on the scale of ``to``."""
    ret = score * (own["expert"] - own["random"]) + own["random"]
    return (ret - to["random"]) / (to["expert"] - to["random"])


def demo_rows(tunes: list[dict] | None) -> list[dict]:
    """The alg2 score on tuning seeds with the deterministic mean-action demonstrations vs the
    sampled ones (the default), every other setting equal. Each arm's scores are normalised by
    its own demonstrations' dataset mean return; the row puts the sampled arm on the
    deterministic arm's scale (``renormalise``), so the paired differences are of returns, and
    gives both arms' BC. The paper preset at 1000 epochs or more is ``DEMO_CHANGE``; any other
    ``DEMO_SHORT``."""
    rows = []
    other = lambda r: {k: v for k, v in r["config"].items() if k not in ("expert_demos", "out", "data_dir")}  # noqa: E731
    for after in tunes or []:
        ca = after["config"]
        if ca["expert_demos"] != "sampled":  # any task: halfcheetah is where Table 1's cells moved most
            continue
        before = next((r for r in tunes if r["config"]["expert_demos"] == "deterministic" and other(r) == other(after)), None)
        if before is None:
            continue
        ref_b, ref_a = before["reference_returns"], after["reference_returns"]
        gb, ga = tune_grid(before), tune_grid(after)
        paper = ca["preset"] == "paper" and ca["epochs"] >= 1000
        for std, lam, bcw in sorted({k[:3] for k in ga} & {k[:3] for k in gb}):
            seeds = [x for x in ca["seeds"] if (std, lam, bcw, x) in ga and (std, lam, bcw, x) in gb]
            b = {x: gb[(std, lam, bcw, x)] for x in seeds}
            a = {x: renormalise(ga[(std, lam, bcw, x)], ref_a, ref_b) for x in seeds}
            bc_b, bc_a = before["bc_scores"].get(str(std)), after["bc_scores"].get(str(std))
            bc_a_same = [renormalise(v, ref_a, ref_b) for v in bc_a or []]
            t = paired(b, a, seeds, bc_a_same)
            t["bc_before"] = float(np.mean(bc_b)) if bc_b else None
            rows.append({
                "change": DEMO_CHANGE if paper else DEMO_SHORT, "env": ca["env"],
                "setting": f"alg2, behaviour w, {ca['expert_trajs']} trajectories, preset {ca['preset']}, {ca['epochs']} "
                           f"epochs, lambda {lam:g}, BC weight {bcw:g}, policy std {std:g}",
                "before": "deterministic actions", "after": "sampled actions (the demonstrator's own; default)",
                "metric": "normalised score at the end of training, mean over the tuning seeds, both arms on the "
                          f"deterministic arm's references (expert {ref_b['expert']:.0f}, random {ref_b['random']:.0f})",
                "tuning_seeds": t,
                "note": f"sampled arm on its own references (expert {ref_a['expert']:.0f}): "
                        f"{np.mean([ga[(std, lam, bcw, x)] for x in seeds]):.3f}",
                "runs": [prov(before, before.get("file", DEMO_DIR)), prov(after, after.get("file", DEMO_DIR))]})
    return rows


ROLLOUT_CHANGE = "adversarial IL rollouts"
ROLLOUT_SHORT = "adversarial IL rollouts (shortened epochs)"
ROLLOUTS_FILE = "advil_rollouts.json"
ROLLOUTS_PATTERN = "advil_rollouts*.json"
"""every summarise_runs.py file of advil rollout-count runs (e.g. ``advil_rollouts_cpu.json``
beside the GPU pair's ``advil_rollouts.json``); each gives its own rows"""
ROLLOUTS_BEFORE, ROLLOUTS_AFTER = 1000, 5000
SIMULATOR_NAMES = {"mjx": "MJX", "mujoco": "C MuJoCo"}


def simulator(run: dict) -> str:
    """The simulator an advil run stepped: its record's ``true_env_sim``; MJX for runs recorded
    before that field (every advil run then rolled out in MJX)."""
    return run.get("true_env_sim") or "mjx"


def rollout_files() -> list[str]:
    return sorted(os.path.basename(p) for p in glob.glob(os.path.join(RESULTS, ROLLOUTS_PATTERN)))


def rollout_rows(runs: list[dict] | None, source: str = ROLLOUTS_FILE) -> list[dict]:
    """Adversarial IL with 1000 vs 5000 rollouts per epoch on tuning seeds.

    ``runs``: summarise_runs.py rows (each with its run's ``config``). A 1000-rollout run and a
    5000-rollout run of ``advil`` whose configs differ in nothing else make one row (mean final
    score, per-seed paired differences, the BC trained beside them); the paper preset's pair at
    1000 epochs or more is ``ROLLOUT_CHANGE`` (it retires the pending GPU entry), a shorter pair
    ``ROLLOUT_SHORT``. Every task's pair makes a row, halfcheetah's too (the pending entry
    retires once ``ENVS`` have theirs). (advil rolls out in the true env: no model fit enters it.)"""
    rows = []
    usable = [r for r in runs or [] if r.get("config") and r["config"]["algo"] == "advil"]

    def other(r):  # the run's settings but the rollout count, with the simulator it stepped
        return {**{k: v for k, v in r["config"].items() if k != "rollouts"}, "simulator": simulator(r)}
    for after in usable:
        ca = after["config"]
        if ca["rollouts"] != ROLLOUTS_AFTER:
            continue
        before = next((r for r in usable if r["config"]["rollouts"] == ROLLOUTS_BEFORE and other(r) == other(after)), None)
        if before is None:
            continue
        paper = ca["preset"] == "paper" and ca["epochs"] >= 1000
        sb, sa = dict(zip(before["seeds"], before["scores"])), dict(zip(after["seeds"], after["scores"]))
        seeds = [x for x in after["seeds"] if x in sb]
        rows.append({
            "change": ROLLOUT_CHANGE if paper else ROLLOUT_SHORT, "env": ca["env"],
            "setting": f"advil, behaviour {ca['behaviour']}, {ca['expert_trajs']} trajectories ({ca['expert_demos']}), "
                       f"preset {ca['preset']}, {ca['epochs']} epochs, horizon {ca['horizon']}, policy std {ca['policy_std']:g}, "
                       f"simulator {SIMULATOR_NAMES[simulator(after)]}",
            "before": f"--rollouts {ROLLOUTS_BEFORE}", "after": f"{ROLLOUTS_AFTER} rollouts per epoch (the default)",
            "metric": "normalised score at the end of training, mean over the tuning seeds",
            "tuning_seeds": paired(sb, sa, seeds, after.get("bc_scores")),
            "runs": [prov(before, source), prov(after, source)]})
    return rows


def length_rows(tl: dict | None) -> list[dict]:
    if not tl:
        return []
    rows = []
    for env, v in tl["verdict"].items():
        cells = [c for c in tl["cells"] if c["env"] == env]
        spans = sorted({"-".join(str(e) for e in c["window"]) for c in cells})
        rows.append({
            "change": "training length", "env": env,
            "setting": f"{len(cells)} recorded cells, epochs {' / '.join(spans)}",
            "before": "1000 epochs", "after": "2000 epochs (paper preset)",
            "metric": "largest lower bound of the per-cell slope interval (score per 1000 epochs)",
            "tuning_seeds": None,
            "all_seeds": {"rising_cells": v["rising_cells"], "rising_at_2000": v.get("rising_at_2000", []),
                          "max_slope_lower": max(c["slope"][1] for c in cells)},
            "note": "reported seeds' records (the evaluation curves already logged), not a tuning run",
            "runs": [prov(tl, "training_length.json")]})
    return rows


PENDING = [
    {"change": "model fits to early stopping (one-step error)", "before": "--model-max-epochs 30 --model-finetune-epochs 3",
     "after": "the paper preset's early stopping (max 200 epochs, patience 5; fine-tune 10)",
     "command": "bash experiments/gpu_fit_protocol.sh OUT_DIR BUDGET_S", "done_by_rows": FIT_CHANGE},
    {"change": "model fits to early stopping (alg2 score)", "before": "--model-max-epochs 30 --model-finetune-epochs 3",
     "after": "the paper preset's early stopping (max 200 epochs, patience 5; fine-tune 10)",
     "command": "bash experiments/gpu_protocol_rows.sh OUT_DIR BUDGET_S with ROWS=fit, or gpu_fit_protocol.sh's alg2 "
                "score stage (python experiments/tune_alg2.py --env ENV --preset paper --epochs 1000 --penalty-coefs LAMBDA on tuning seeds "
                "10-12, with and without --model-max-epochs 30 --model-finetune-epochs 3, "
                "--out experiments/results/fit_score/ENV_{capped,early}.json)", "done_by_rows": SCORE_CHANGE},
    {"change": DEMO_CHANGE, "before": "deterministic actions (--expert-demos deterministic)",
     "after": "sampled actions (the default)",
     "command": "bash experiments/gpu_protocol_rows.sh OUT_DIR BUDGET_S with ROWS=demos (tuning seeds, 1000 epochs), "
                "or bash experiments/gpu_run_all.sh OUT_DIR BUDGET_S with RUN_ALGOS=alg2 RUN_BEHAVIOURS=w "
                "RUN_ABLATION=det-demos TRAIN_ARGS='--expert-demos deterministic' RUN_DATA='expert_det w' (Table 1's "
                "alg2 w cells, reported seeds, as ablations: results/table1.md, 'Ablations'); on tuning seeds: python "
                "experiments/tune_alg2.py --env ENV --preset paper --epochs 2000 --penalty-coefs LAMBDA --expert-demos D "
                "--out experiments/results/alg2_demos/ENV_D.json for D in deterministic sampled",
     "done_by_rows": DEMO_CHANGE},
    {"change": "adversarial IL rollouts", "before": "--rollouts 1000", "after": "5000 rollouts per epoch (the default)",
     "command": "bash experiments/gpu_protocol_rows.sh OUT_DIR BUDGET_S with ROWS=advil, or "
                "bash experiments/gpu_advil_rollouts.sh OUT_DIR BUDGET_S (python -m mboil_jax.train --env ENV --algo advil "
                "--preset paper --epochs 1000 --seeds 10 11 12 --rollouts R --run-dir RUNS/ENV_rR for R in 1000 5000, "
                "then python experiments/summarise_runs.py advil_rollouts RUNS/*_r*; on the 2-core CPU, in C MuJoCo "
                "(--true-env-sim mujoco, the CPU default since commit 76f5f94), hopper's 200 epochs at 5000 rollouts "
                "took 1742 s, BC and evaluations included (results/advil_rollouts_cpu.json), so 1000 epochs are about 8,500 s there; in MJX "
                "one epoch took 133 s, results/logs/9abba20/advil_cpu_speed_probe.log)",
     "done_by_rows": ROLLOUT_CHANGE},
]


def fmt(v) -> str:
    return "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))


def markdown(rows: list[dict], pending: list[dict], p: dict) -> str:
    lines = ["# Protocol changes: before and after", "",
             "One row per change, on hopper and walker2d (and halfcheetah where a row says so). Scores are normalised by the demonstrations' dataset "
             "mean return unless the row says otherwise; 'tuning seeds' are seeds 10-12 (disjoint from the "
             "reported 0-4); the fine-tune rows give the one-step model error instead of a score.", "",
             "| change | env | setting | before | after | tuning seeds: before → after | all seeds: before → after | source |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t, a = r.get("tuning_seeds") or {}, r.get("all_seeds") or {}
        tune = f"{fmt(t.get('before'))} → {fmt(t.get('after'))}" if t else "-"
        if "d4rl" in t:
            tune += f" (D4RL {fmt(t['d4rl'])})"
        if "paired_diff" in t:
            bc = f"{fmt(t['bc_before'])} → {fmt(t.get('bc'))}" if "bc_before" in t else fmt(t.get("bc"))
            tune += f" (per seed {', '.join(f'{d:+.3f}' for d in t['paired_diff'])}; BC {bc})"
        if "behaviour_before" in t:
            tune += f"; behaviour held-out {fmt(t['behaviour_before'])} → {fmt(t['behaviour_after'])}"
        if t and r.get("note"):
            tune += f"; {r['note']}"
        if "before" in a:
            every = f"{fmt(a['before'])} → {fmt(a['after'])} ({a['seeds']} seeds)"
            if "d4rl" in a:
                every += f" (D4RL {fmt(a['d4rl'])})"
        elif "rising_cells" in a:
            every = ("rising at 1000: " + ", ".join(a["rising_cells"])) if a["rising_cells"] else "none shown rising at 1000"
            if a.get("rising_at_2000"):
                every += "; still rising at 2000: " + ", ".join(a["rising_at_2000"])
            every += f"; largest slope lower bound {a['max_slope_lower']:+.3f}"
        else:
            every = "-"
        src = "; ".join(f"{x['source']} ({x['device']}, commit {str(x['commit'])[:12]}, {x['wall_s']} s)"
                        for x in r["runs"])
        lines.append(f"| {r['change']} | {r['env']} | {r['setting']} | {r['before']} | {r['after']} | {tune} | "
                     f"{every} | {src} |")
    if pending:
        lines += ["", "## Pending", ""]
        lines += [f"* {x['change']}: {x['before']} → {x['after']}; `{x['command']}`" for x in pending]
    lines += ["", "Commands of the sources: see each file's `command` field (protocol.json lists them).",
              f"Assembled by `{p['command']}`, commit {p['commit']}, {p['device']}, {p['wall_s']} s."]
    return "\n".join(lines) + "\n"


def main() -> None:
    t0 = time.time()
    ft = load("finetune_expert.json")
    rows = (bc_rows(load("bc_demos.json")) + finetune_rows(ft) + fit_rows(ft) + fit_score_rows(load_dir(FIT_SCORE_DIR))
            + demo_rows(load_dir(DEMO_DIR)) + [r for name in rollout_files() for r in rollout_rows(load(name), name)] + length_rows(load("training_length.json")))
    # a pending entry with ``done_by_rows`` leaves the list once its rows cover every task
    pending = [x for x in PENDING if {r["env"] for r in rows if r["change"] == x.get("done_by_rows")} < set(ENVS)]
    from mboil_jax.util.io import atomic_write_json, atomic_write_text
    from mboil_jax.util.provenance import record

    p = record(t0, "python experiments/protocol.py")
    atomic_write_json(os.path.join(RESULTS, "protocol.json"), {"rows": rows, "pending": pending, **p})
    atomic_write_text(os.path.join(RESULTS, "protocol.md"), markdown(rows, pending, p))
    print(f"{len(rows)} rows, {len(pending)} pending")


if __name__ == "__main__":
    main()
