"""The penalty's two choices, made by one written procedure on every task:

1. **Estimator** (from ``experiments/results/uncertainty.json``, variant ``default``: the
   model train fits, no policy training involved): a candidate passes a task when, on the
   BC policy's true-env rollout states, Spearman rho(U, true one-step error) >= 0.5 and U's
   p90 / p10 >= 2, and its median on uniform-random actions exceeds its median on held-out
   behaviour transitions. Among the estimators that pass on every task, the one with the
   largest smallest rho over the tasks; ties (within 0.02) go to ``aleatoric``, the paper's.
2. **lambda per task** (from ``tune_alg2.py`` records on tuning seeds 10, 11, 12, disjoint
   from the reported seeds' expert subsets): the grid value with the highest mean final
   score; a value within 0.01 of the best that is smaller wins (less pessimism for equal
   score). Several records of one choice (a grid extended past its edge by a later run on
   the same seeds and setting) are merged into one grid before choosing.
3. **The fall rule on model rollouts** (where a task was tuned both with it, the default, and
   with a fixed horizon, ``--no-model-terminate``): each setting's chosen lambda; the fixed
   horizon wins only when its mean final score beats the rule's by more than 0.01.

    python experiments/select_penalty.py estimator
    python experiments/select_penalty.py lambda --tune-files results/tune_penalty_hopper.json ...

Prints the choice (one word / number on the last line) and writes
``experiments/results/penalty_selection.json`` with every candidate's numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
PAPER_ESTIMATOR = "aleatoric"
TIE_RHO = 0.02
TIE_SCORE = 0.01
NO_TERMINATE = "/no-terminate"  # the key suffix of a choice tuned with fixed-horizon model rollouts
MERGE_FREE = ("penalty_coefs", "out")  # config fields in which records merged into one grid may differ


def estimator_table(unc: dict) -> dict:
    """Per estimator and task: rho, p90/p10, medians on random actions / held-out behaviour, pass."""
    out = {}
    for env, rep in unc.items():
        for k in rep["estimators"]:
            u = rep["policies"]["bc"]["u"][k]
            rand = rep["sets"]["behaviour_states_random_actions"]["u"][k]["p50"]
            held = rep["sets"]["behaviour_heldout"]["u"][k]["p50"]
            ok = u["spearman"] >= 0.5 and u["p90_p10"] >= 2.0 and rand > held
            out.setdefault(k, {})[env] = {"spearman": u["spearman"], "p90_p10": u["p90_p10"],
                                          "median_random_actions": rand, "median_behaviour_heldout": held, "pass": ok}
    return out


def choose_estimator(table: dict) -> tuple[str | None, str]:
    passing = {k: min(t["spearman"] for t in v.values()) for k, v in table.items() if all(t["pass"] for t in v.values())}
    if not passing:
        return None, "no estimator passes on every task"
    best = max(passing.values())
    near = [k for k, r in passing.items() if r >= best - TIE_RHO]
    pick = PAPER_ESTIMATOR if PAPER_ESTIMATOR in near else max(near, key=lambda k: passing[k])
    return pick, f"passing on every task (smallest rho): {passing}; within {TIE_RHO} of the best: {near}"


def u_refs(tune: dict) -> dict:
    """Per tuning seed, the U_ref of its lane's model (None where the fit did not record one)."""
    return {s: f.get("penalty_ref") for s, f in zip(tune["config"]["seeds"], tune["model_fits"])}


def chunk_means(tune: dict, keys: tuple[str, ...]) -> dict:
    """Per lambda (str), the mean over seeds, per evaluation chunk, of each run metric in
    ``keys``, of U / U_ref ('u_over_ref') and of the true-env score ('eval_score'), and of the
    final score ('final_score', one entry). Refuses a record whose runs lack a key."""
    refs = u_refs(tune)
    out: dict = {}
    for r in tune["runs"]:
        missing = [k for k in keys if k not in r]
        if missing:
            raise SystemExit(f"tune record lacks {missing} (written before tune_alg2 kept them): re-run it")
        m = {**{k: r[k] for k in keys}, "u_over_ref": [u / refs[r["seed"]] for u in r["uncertainty_mean"]],
             "eval_score": r["curve"], "final_score": [r["final_score"]]}
        lam = out.setdefault(str(float(r["penalty_coef"])), {k: [] for k in m})
        for k, v in m.items():
            lam[k].append(v)
    return {lam: {k: [sum(col) / len(col) for col in zip(*v)] for k, v in d.items()} for lam, d in out.items()}


def penalty_signal(tune: dict) -> dict[float, list[float]]:
    """Per lambda, per seed: U along the training rollouts over the lane's U_ref, last chunk."""
    refs = u_refs(tune)
    out: dict[float, list[float]] = {}
    for r in tune["runs"]:
        if r.get("uncertainty_mean") and refs.get(r["seed"]):
            out.setdefault(float(r["penalty_coef"]), []).append(r["uncertainty_mean"][-1] / refs[r["seed"]])
    return out


def rollout_signal(tune: dict, metric: str) -> dict[float, list[float]]:
    """Per lambda, per seed: a training metric of the model rollouts at the last chunk (absent
    from records written before tune_alg2 kept it)."""
    out: dict[float, list[float]] = {}
    for r in tune["runs"]:
        if r.get(metric):
            out.setdefault(float(r["penalty_coef"]), []).append(r[metric][-1])
    return out


def lambda_rows(tune: dict) -> list[dict]:
    """The record's grid rows (one per lambda) with U / U_ref, the terminated fraction and the
    PPO reward of the last chunk, per seed."""
    sig = penalty_signal(tune)
    term, rew = rollout_signal(tune, "terminated_frac"), rollout_signal(tune, "reward_mean")
    return [dict(r, u_over_ref_last=sig.get(float(r["penalty_coef"])),
                 terminated_frac_last=term.get(float(r["penalty_coef"])), reward_mean_last=rew.get(float(r["penalty_coef"])))
            for r in tune["summary"]]


def pick_lambda(rows: list[dict]) -> float:
    """The lambda with the highest mean final score; a smaller one within TIE_SCORE wins."""
    best = max(r["final_mean"] for r in rows)
    near = sorted((r for r in rows if r["final_mean"] >= best - TIE_SCORE), key=lambda r: r["penalty_coef"])
    return float(near[0]["penalty_coef"])


def tune_key(tune: dict) -> str:
    """The choice a tune record informs: env / estimator / model step [/ behaviour data other than
    w] [/ preset] [/ no-terminate]."""
    cfg = tune["config"]
    key = f"{cfg['env']}/{cfg['penalty']}/{cfg.get('model_step', 'sample')}"
    if cfg.get("behaviour", "w") != "w":
        key += f"/{cfg['behaviour']}"  # tuned on other behaviour data: that data's cells' lambda
    if cfg.get("preset", "paper") != "paper":
        key += f"/{cfg['preset']}"
    if cfg.get("model_terminate", True) is False:
        key += NO_TERMINATE  # fixed-horizon model rollouts: a different reward landscape
    return key


def config_of(tune: dict) -> dict:
    """A tune record's config, with the fields added since older records were written at their
    values then (``behaviour`` w)."""
    return {"behaviour": "w", **tune["config"]}


def bc_lists(bc) -> dict[str, list[float]]:
    """A record's BC scores per policy std (records before the std grid hold one list)."""
    return bc if isinstance(bc, dict) else {"": bc}


def group_tunes(paths: list[str]) -> dict[str, list[tuple[str, dict]]]:
    """Tune records by the choice they inform. Several records of one choice (a grid extended
    by a later run) merge only when they ran the same setting on the same seeds (config equal
    but for the lambda grid), share the BC baseline to 1e-6 (the same BC policies: a check that
    the runs reproduce each other) and no lambda twice; else SystemExit naming the files."""
    groups: dict[str, list[tuple[str, dict]]] = {}
    for path in paths:
        with open(path) as f:
            tune = json.load(f)
        if tune.get("complete") is False:
            raise SystemExit(f"{path}: the progress of a sweep stopped at epoch {tune.get('epochs_done')} of "
                             f"{tune.get('epochs')} (tune_alg2.py writes it until the sweep finishes), not a record")
        groups.setdefault(tune_key(tune), []).append((path, tune))
    for key, group in groups.items():
        (p0, t0), seen = group[0], {float(r["penalty_coef"]) for r in group[0][1]["summary"]}
        base = {k: v for k, v in config_of(t0).items() if k not in MERGE_FREE}
        bc0 = t0["bc_scores"]
        for p, t in group[1:]:
            cfg = {k: v for k, v in config_of(t).items() if k not in MERGE_FREE}
            diff = sorted(k for k in set(base) | set(cfg) if base.get(k) != cfg.get(k))
            if diff:
                raise SystemExit(f"{p} and {p0} inform {key} but differ in config {diff}: not one grid")
            bc, ref = bc_lists(t["bc_scores"]), bc_lists(bc0)
            same_bc = bc.keys() == ref.keys() and all(
                len(bc[k]) == len(ref[k]) and all(abs(x - y) <= 1e-6 for x, y in zip(bc[k], ref[k])) for k in bc)
            if not same_bc:
                raise SystemExit(f"{p} and {p0} inform {key} but their BC scores differ ({t['bc_scores']} vs {bc0}): "
                                 "the runs do not reproduce each other")
            lams = {float(r["penalty_coef"]) for r in t["summary"]}
            if lams & seen:
                raise SystemExit(f"{p} repeats lambda {sorted(lams & seen)} of an earlier record of {key}")
            seen |= lams
    return groups


def termination_choice(lam: dict) -> dict:
    """Per choice recorded both with the task's fall rule on model rollouts (the default) and
    without it (``/no-terminate``): each setting's chosen lambda and its mean final score; the
    fixed horizon is chosen only when it beats the rule by more than TIE_SCORE."""
    out = {}
    for key in sorted(k for k in lam if not k.endswith(NO_TERMINATE) and k + NO_TERMINATE in lam):
        arms = {}
        for name, rec in (("terminate", lam[key]), ("no-terminate", lam[key + NO_TERMINATE])):
            row = next(r for r in rec["grid"] if float(r["penalty_coef"]) == float(rec["choice"]))
            arms[name] = {"lambda": float(rec["choice"]), "final_mean": row["final_mean"], "final_std": row["final_std"],
                          "grid": sorted(float(r["penalty_coef"]) for r in rec["grid"])}
        off_wins = arms["no-terminate"]["final_mean"] > arms["terminate"]["final_mean"] + TIE_SCORE
        out[key] = dict(arms, choice="no-terminate" if off_wins else "terminate")
    return out


def write_lambda_md(lam: dict, term: dict, path: str) -> None:
    """The lambda grid of every recorded task as a table, then the termination choices
    (``termination_choice``) (``penalty_selection_lambda.md``)."""
    from mboil_jax.util.io import atomic_write_text

    lines = ["# Penalty coefficient lambda per task", "",
             "Chosen by `experiments/select_penalty.py lambda` (module docstring: highest mean final score over the "
             "tuning seeds; a smaller value within 0.01 of the best wins). Final score: 50 episodes per seed. "
             "U / U_ref: U along the training rollouts at the last chunk over the lane's U_ref, per seed. "
             "Terminated: the fraction of those model rollouts that ended on the task's termination rule; "
             "reward: their mean PPO reward (score - lambda * U / U_ref), per seed ('-': not recorded).", "",
             "| task / estimator / model step | preset, epochs | lambda | BC weight | final mean ± std | minus BC | U / U_ref per seed | terminated per seed | reward per seed | chosen | device, commit, wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, rec in sorted(lam.items()):
        for r in sorted(rec["grid"], key=lambda r: (r["penalty_coef"], r.get("bc_coef", 0))):
            sig = r.get("u_over_ref_last")
            per_seed = {k: " / ".join(f"{x:.2f}" for x in r[k]) if r.get(k) else "-"
                        for k in ("terminated_frac_last", "reward_mean_last")}
            lines.append(f"| {key} | {rec.get('preset')}, {rec['epochs']} | {r['penalty_coef']:g} | {r.get('bc_coef', '-')} | "
                         f"{r['final_mean']:.3f} ± {r['final_std']:.3f} | {r['minus_bc_mean']:+.3f} | "
                         f"{' / '.join(f'{x:.2f}' for x in sig) if sig else '-'} | "
                         f"{per_seed['terminated_frac_last']} | {per_seed['reward_mean_last']} | "
                         f"{'yes' if r['penalty_coef'] == rec['choice'] else ''} | "
                         f"{r.get('device', rec.get('device'))}, {str(r.get('commit', rec.get('commit')))[:7]}, "
                         f"{r.get('wall_s', rec.get('wall_s'))} |")
        bc = rec["bc_scores"]  # a list, or per policy std (its BC is the same policy) a list
        bc = next(iter(bc.values())) if isinstance(bc, dict) else bc
        lines.append(f"| {key} | | BC | | {sum(bc) / len(bc):.3f} | | | | | | seeds {rec['seeds']} |")
    if term:
        lines += ["", "## The fall rule on model rollouts, or a fixed horizon", "",
                  "Where a task was tuned both ways: each setting's chosen lambda and its mean final score; the fixed "
                  f"horizon (`--no-model-terminate`) is chosen only when it beats the rule by more than {TIE_SCORE}.", "",
                  "| task / estimator / model step | with the rule: lambda, final | fixed horizon: lambda, final (grid) | chosen |",
                  "|---|---|---|---|"]
        for key, t in term.items():
            on, off = t["terminate"], t["no-terminate"]
            lines.append(f"| {key} | {on['lambda']:g}, {on['final_mean']:.3f} ± {on['final_std']:.3f} | "
                         f"{off['lambda']:g}, {off['final_mean']:.3f} ± {off['final_std']:.3f} "
                         f"({' / '.join(f'{x:g}' for x in off['grid'])}) | {t['choice']} |")
    atomic_write_text(path, "\n".join(lines) + "\n")


def main(argv=None):
    from mboil_jax.util.io import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["estimator", "lambda"])
    ap.add_argument("--uncertainty", default=os.path.join(RESULTS, "uncertainty.json"))
    ap.add_argument("--variant", default="default")
    ap.add_argument("--tune-files", nargs="*", default=[])
    ap.add_argument("--out", default=os.path.join(RESULTS, "penalty_selection.json"))
    args = ap.parse_args(argv)
    sel = {}
    if os.path.exists(args.out):
        with open(args.out) as f:
            sel = json.load(f)
    if args.what == "estimator":
        with open(args.uncertainty) as f:
            unc = json.load(f)[args.variant]
        table = estimator_table(unc)
        pick, why = choose_estimator(table)
        sel["estimator"] = {"choice": pick, "why": why, "table": table, "source": os.path.relpath(args.uncertainty, HERE),
                            "variant": args.variant}
        answer = pick or "none"
    else:
        sel.setdefault("lambda", {})
        answers = []
        for key, group in group_tunes(args.tune_files).items():
            rows, first = [], group[0][1]
            for path, tune in group:
                prov = {"source": os.path.basename(path), "commit": tune.get("commit"), "device": tune.get("device"),
                        "wall_s": tune.get("wall_s")}
                rows += [dict(r, **prov) for r in lambda_rows(tune)]
            lam = pick_lambda(rows)
            sources = [os.path.basename(p) for p, _ in group]
            sel["lambda"][key] = {
                "choice": lam, "grid": rows, "bc_scores": first["bc_scores"],
                "source": sources[0] if len(sources) == 1 else sources,
                "seeds": first["config"]["seeds"], "epochs": first["config"]["epochs"],
                "preset": first["config"].get("preset"), "commit": first.get("commit"),
                "device": first.get("device"), "wall_s": first.get("wall_s")}
            answers.append(f"{first['config']['env']}={lam}")
        sel["termination"] = termination_choice(sel["lambda"])
        answer = " ".join(answers)
    atomic_write_json(args.out, sel)
    if args.what == "lambda":
        write_lambda_md(sel["lambda"], sel["termination"], os.path.splitext(args.out)[0] + "_lambda.md")
    print(answer)
    return answer


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(HERE))
    main()
