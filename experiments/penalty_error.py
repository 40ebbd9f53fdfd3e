"""Does the penalty (or a shorter horizon) keep the policy where T_l is right? Per sample.

For the recorded cells of one task's horizon and penalty study (H in {1, 5, 10, 15, 25} at the
tuned lambda, the other lambdas at H = 10; the same seeds, expert subsets and T_l throughout),
``python -m mboil_jax.diagnose --policy-file``
rolls each seed's trained policy (and the BC beside it) out in the true env (256 behaviour
start states, 25 steps) and measures T_l's one-step error on every one of those transitions and
U there. This collects, per lambda and seed: the error's mean / median / p90 on the policy's
own transitions and on BC's, the fraction of transitions with error above ``--threshold``, U's
median / p90, Spearman(error, U) per sample, and the seed's final score; and across the
policies, Spearman(mean error on the policy's transitions, score).

    python experiments/penalty_error.py --env hopper [--seeds 0 1 2] [--runs-root runs/penalty_error]

A diagnose already in ``RUNS_ROOT/<cell>-s<seed>/uncertainty.json`` is read, not re-run.
Writes experiments/results/penalty_error_ENV.{json,md} (no per-sample arrays).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

from common import RESULTS, fit_summary, recorded  # noqa: E402
from horizon import cell_of, plan  # noqa: E402

from mboil_jax.util import provenance  # noqa: E402
from mboil_jax.util.io import atomic_write_json, atomic_write_text, file_sha256  # noqa: E402


def study_cells(env: str) -> list[tuple[int, float, object]]:
    """(H, lambda, Cell) of the task's horizon and penalty study, by H then lambda."""
    from horizon import tuned_lambda

    out = [(h, float(tuned_lambda(env) if c is None else c), cell_of(env, h, c)) for _, h, c in plan(env)]
    return sorted(out, key=lambda t: (t[0], t[1]))


def run_diagnose(env: str, cell, seed: int, runs_root: str, name: str) -> str:
    """The diagnose of ``cell``'s seed ``seed`` (run if absent); returns its out dir. Files go by
    ``name``, the name its record was recorded as (``common.recorded``'s ``record_of``)."""
    out = os.path.join(runs_root, f"{name}-s{seed}")
    policy = os.path.join(RESULTS, "policies", f"{name}.npz")
    if not os.path.exists(policy):
        raise SystemExit(f"{policy}: no exported policy for {name} (experiments/export_policies.py)")
    if cached_for(out, policy):
        return out
    cmd = [sys.executable, "-m", "mboil_jax.diagnose", "--env", env, "--behaviour", cell.behaviour, "--expert-trajs",
           str(cell.expert_trajs), "--seed", str(seed), "--preset", "paper", "--policy-file", policy, "--out-dir", out]
    os.makedirs(out, exist_ok=True)
    t0 = time.time()
    with open(os.path.join(out, "log.txt"), "w") as log:
        r = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=os.path.dirname(HERE))
    if r.returncode:
        raise SystemExit(f"diagnose of {name} seed {seed} failed (exit {r.returncode}; {out}/log.txt)")
    with open(os.path.join(out, "run.json"), "w") as f:
        json.dump({"command": " ".join(["python", *cmd[1:]]), "wall_s": round(time.time() - t0, 1),
                   "policy_sha256": file_sha256(policy)}, f)
    return out


def cached_for(out: str, policy: str) -> bool:
    """Whether the diagnose in ``out`` measured this ``policy`` file: the sha256 its run.json
    records, or, for one recorded before it kept that, a policy file older than the diagnose (a
    cell re-run since, e.g. at a new lambda, exports a newer one and is measured again)."""
    done = os.path.join(out, "uncertainty.json")
    if not os.path.exists(done):
        return False
    try:
        with open(os.path.join(out, "run.json")) as f:
            sha = json.load(f).get("policy_sha256")
    except (OSError, ValueError):
        sha = None
    if sha is not None:
        return sha == file_sha256(policy)
    return os.path.getmtime(policy) < os.path.getmtime(done)


def measuring_model(fit: dict) -> str:
    """The T_l a diagnose measured with (its ``model_fit``), in words: shared fit and fine-tune
    epochs, stop reasons, the shared fit's cache tag."""
    sh = fit.get("shared_fit") or {}
    own = f"fine-tune {fit.get('epochs')} ({fit.get('stop')})"
    return (f"shared {sh.get('epochs')} ({sh.get('stop')}, {str(sh.get('tag'))[:8]}); " if sh else "") + own


def stats(d: dict, which: str, threshold: float) -> dict:
    from scipy.stats import spearmanr

    e, u = np.asarray(d["samples"][which]["error"]), np.asarray(d["samples"][which]["u"])
    return {"transitions": int(len(e)), "error_mean": float(e.mean()), "error_p50": float(np.median(e)),
            "error_p90": float(np.quantile(e, 0.9)), "error_above_threshold": float((e > threshold).mean()),
            "u_p50": float(np.median(u)), "u_p90": float(np.quantile(u, 0.9)),
            "spearman_error_u": float(spearmanr(e, u)[0])}


def main(argv=None) -> dict:
    from scipy.stats import spearmanr

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="hopper")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--threshold", type=float, default=0.1, help="one-step error (state units) counted as large")
    ap.add_argument("--runs-root", default="runs/penalty_error")
    args = ap.parse_args(argv)
    t0 = time.time()
    rows, seen = [], set()
    for h, lam, cell in study_cells(args.env):
        rec = recorded(cell)
        if rec is None or rec.get("scores") is None:
            print(f"{cell.name}: not run, skipped", flush=True)
            continue
        name = rec.get("record_of", cell.name)  # the name its files carry
        if name in seen:  # one record standing for two cells is measured once
            continue
        seen.add(name)
        lam = lam if rec.get("penalty_coef") is None else float(rec["penalty_coef"])  # what it ran (stale or not)
        for seed in args.seeds:
            out = run_diagnose(args.env, cell, seed, args.runs_root, name)
            with open(os.path.join(out, "uncertainty.json")) as f:
                d = json.load(f)
            algo = next(k for k in d["policies"] if k != "bc" and k != "random")
            with open(os.path.join(out, "run.json")) as f:
                run = json.load(f)
            rows.append({"horizon": h, "lambda": lam, "cell": name, "seed": seed,
                         "score": float(rec["scores"][list(rec["seeds"]).index(seed)]),
                         "policy": stats(d, algo, args.threshold), "bc": stats(d, "bc", args.threshold),
                         "diagnose": {"command": run.get("command"), "wall_s": run.get("wall_s"),
                                      "device": provenance.device_name()},
                         "measured_with": measuring_model(d.get("model_fit") or {}), "trained_with": fit_summary(rec)})
            p = rows[-1]["policy"]
            print(f"H {h} lambda {lam:g} seed {seed}: score {rows[-1]['score']:.3f}, T_l error on its transitions "
                  f"{p['error_mean']:.4f} (BC's {rows[-1]['bc']['error_mean']:.4f})", flush=True)
    if not rows:
        raise SystemExit(f"no recorded cells of the {args.env} horizon study")
    rho = spearmanr([r["policy"]["error_mean"] for r in rows], [r["score"] for r in rows])[0] if len(rows) > 2 else None
    out = {"env": args.env, "seeds": args.seeds, "threshold": args.threshold, "rows": rows,
           "spearman_error_vs_score": None if rho is None else float(rho),
           "diagnose_wall_s_total": round(sum(r["diagnose"]["wall_s"] or 0.0 for r in rows), 1),
           **provenance.record(t0, "python experiments/penalty_error.py")}
    path = os.path.join(RESULTS, f"penalty_error_{args.env}")
    atomic_write_json(path + ".json", out)
    atomic_write_text(path + ".md", markdown(out))
    return out


def markdown(out: dict) -> str:
    lines = [f"# Does the penalty (or a shorter horizon) keep the policy where T_l is right? ({out['env']})", "",
             "Per rollout length H and lambda (the horizon study's recorded cells: w data, 3 expert trajectories, "
             "the same seeds and expert subsets; 2000 epochs) and seed: the trained policy's true-env score, "
             "and the one-step error of one T_l per seed (the one `diagnose` fits or loads from the model cache, "
             "the same for every policy of that seed; below, beside the fits each cell trained with) "
             "(state units) on the policy's own true-env transitions (`python -m mboil_jax.diagnose --policy-file`: "
             "256 behaviour start states x 25 steps), beside the same for the BC trained beside it; U is the "
             "aleatoric estimate there. 'large': the fraction of transitions with error above "
             f"{out['threshold']:g}. Spearman: error against U per sample.", "",
             "| H | lambda | seed | score | error mean / p50 / p90 (policy) | large (policy) | error mean (BC) | large (BC) | "
             "U p50 / p90 (policy) | Spearman error-U (policy) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["rows"]:
        p, b = r["policy"], r["bc"]
        lines.append(f"| {r['horizon']} | {r['lambda']:g} | {r['seed']} | {r['score']:.3f} | {p['error_mean']:.4f} / {p['error_p50']:.4f} / "
                     f"{p['error_p90']:.4f} | {p['error_above_threshold']:.3f} | {b['error_mean']:.4f} | "
                     f"{b['error_above_threshold']:.3f} | {p['u_p50']:.4f} / {p['u_p90']:.4f} | {p['spearman_error_u']:.2f} |")
    keys = sorted({(r["horizon"], r["lambda"]) for r in out["rows"]})
    lines += ["", "Means over the seeds:", "", "| H | lambda | score | error mean (policy) | error mean (BC) | large (policy) |",
              "|---|---|---|---|---|---|"]
    for h, lam in keys:
        rs = [r for r in out["rows"] if (r["horizon"], r["lambda"]) == (h, lam)]
        lines.append(f"| {h} | {lam:g} | {np.mean([r['score'] for r in rs]):.3f} | {np.mean([r['policy']['error_mean'] for r in rs]):.4f} | "
                     f"{np.mean([r['bc']['error_mean'] for r in rs]):.4f} | "
                     f"{np.mean([r['policy']['error_above_threshold'] for r in rs]):.3f} |")
    if out["spearman_error_vs_score"] is not None:
        lines += ["", f"Across the {len(out['rows'])} policies, Spearman(mean error on the policy's transitions, score) = "
                  f"{out['spearman_error_vs_score']:.2f}."]
    measured = sorted({(r["seed"], r.get("measured_with")) for r in out["rows"]}, key=str)
    trained = sorted({(r["horizon"], r["lambda"], r.get("trained_with")) for r in out["rows"]}, key=str)
    lines += ["", "T_l measured with, per seed: " + "; ".join(f"seed {s}: {m}" for s, m in measured) + ".",
              "The cells trained with (their records' fits): " + "; ".join(f"H {h} lambda {lam:g}: {t}" for h, lam, t in trained)
              + "."]
    lines += ["", "Each policy file carries the BC trained beside its cell, so BC's figures repeat where two cells "
              "trained the same BC.", "",
              f"`{out['command']}`, commit {out['commit']}, {out['device']}, {out['wall_s']:.0f} s to collect; the "
              f"diagnoses {out['diagnose_wall_s_total']:.0f} s in all (each one's command, wall time and device in the JSON)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
