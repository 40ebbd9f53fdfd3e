"""A model rollout's next state: a random elite's Gaussian sample (``--model-step sample``, the
paper's "random sample from the ensemble", our default) against a random elite's mean
(``elite_mean``, what the authors' public code steps with), paired on tuning seeds.

Each (env, model step) arm is one ``python -m mboil_jax.train --env ENV --seeds 10 11 12
--model-step STEP`` run (``--preset`` quick unless given), so the arms of one env share each
seed's expert subset, fitted T_l (checked below: the fits' holdout errors must be equal), initial
parameters and BC policy; per seed, the arms differ in the model step alone. Reported per arm:
alg2's scores, the BC beside it, mean U along the last chunk's rollouts over U_ref (per lane);
per env the paired difference elite_mean - sample with its seed-bootstrap 95% interval.

    python experiments/model_step.py --envs hopper walker2d [--seeds 10 11 12] [--preset quick]

Run directories: runs/model_step/ENV-STEP (a finished arm is not re-run). Writes
experiments/results/model_step.{json,md}; the tables' seeds (0-4) are not used.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # this checkout's package
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS, RUNS, run_process, seed_bootstrap  # noqa: E402

STEPS = ("sample", "elite_mean")


def arm_dir(env: str, step: str) -> str:
    return os.path.join(RUNS, "model_step", f"{env}-{step}")


def run_arm(env: str, step: str, seeds: list[int], preset: str, extra: list[str]) -> dict:
    """Runs (unless finished) and returns the arm's summary.json."""
    rd = arm_dir(env, step)
    path = os.path.join(rd, "summary.json")
    if not os.path.exists(path):
        cmd = [sys.executable, "-m", "mboil_jax.train", "--env", env, "--seeds", *map(str, seeds),
               "--model-step", step, "--preset", preset, "--run-dir", rd, "--overwrite", "--no-progress", *extra]
        print(" ".join(cmd), flush=True)
        rc = run_process(cmd)
        if rc != 0 or not os.path.exists(path):
            raise SystemExit(f"{env} {step}: the trainer exited {rc} without {path}")
    with open(path) as f:
        s = json.load(f)
    if s.get("model_step", step) != step or list(s["seeds"]) != list(seeds):
        raise SystemExit(f"{path}: model_step {s.get('model_step')} / seeds {s['seeds']}, expected {step} / {seeds}")
    return s


def arm_row(s: dict) -> dict:
    a = s["results"]["alg2"]
    return {"model_step": s.get("model_step"), "scores": a["scores"], "mean": float(np.mean(a["scores"])),
            "bc_scores": s["results"]["bc"]["scores"], "u_over_ref": a["penalty_signal"]["u_over_ref"],
            "holdout_mse_elites": [m["holdout_mse_elites"] for m in a["model_fits"]],
            "penalty_ref": [m["penalty_ref"] for m in a["model_fits"]],
            "expert_sha256": s["expert_sha256"], "behaviour_sha256": s["behaviour_sha256"],
            "command": s["command"], "commit": s["commit"], "device": s["device"], "wall_s": s["wall_s"]}


def compare(env: str, arms: dict) -> dict:
    """Paired difference elite_mean - sample; the fits must be the same models."""
    a, b = arms["sample"], arms["elite_mean"]
    same_fit = bool(np.allclose(a["holdout_mse_elites"], b["holdout_mse_elites"], rtol=1e-6)
                    and np.allclose(a["penalty_ref"], b["penalty_ref"], rtol=1e-6))
    d, lo, hi = seed_bootstrap(np.asarray(b["scores"], float) - np.asarray(a["scores"], float))
    return {"env": env, "same_model_fits": same_fit, "elite_mean_minus_sample": d, "interval95": [lo, hi],
            "pairs_favouring_elite_mean": int(np.sum(np.asarray(b["scores"]) > np.asarray(a["scores"]))),
            "bc_identical": bool(np.allclose(a["bc_scores"], b["bc_scores"]))}


def markdown(rows: dict, cmps: list[dict], cmd: str) -> str:
    out = ["# Model step: sample vs elite_mean", "",
           "alg2 (quick preset unless the command says otherwise) on tuning seeds; per seed the two arms share the "
           "expert subset, the fitted T_l, the initial parameters and the BC policy, so the differences are paired. "
           "U/U_ref: mean U along the last chunk's training rollouts over U on the model's own training data, per lane.",
           "", "| env | model step | alg2 per seed | alg2 mean | BC per seed | U/U_ref per lane | wall s | commit | hardware |",
           "|---|---|---|---|---|---|---|---|---|"]
    f = lambda xs: " / ".join(f"{x:.3f}" for x in xs)  # noqa: E731
    for env, arms in rows.items():
        for step, r in arms.items():
            out.append(f"| {env} | {step} | {f(r['scores'])} | {r['mean']:.3f} | {f(r['bc_scores'])} | "
                       f"{f(r['u_over_ref'])} | {r['wall_s']:.0f} | {r['commit'][:12]} | {r['device']} |")
    out += ["", "| env | elite_mean - sample (paired mean) | seed-bootstrap 95% interval | pairs favouring elite_mean | "
            "same model fits | same BC |", "|---|---|---|---|---|---|"]
    for c in cmps:
        out.append(f"| {c['env']} | {c['elite_mean_minus_sample']:+.3f} | [{c['interval95'][0]:+.3f}, "
                   f"{c['interval95'][1]:+.3f}] | {c['pairs_favouring_elite_mean']} / {len(rows[c['env']]['sample']['scores'])} | "
                   f"{'yes' if c['same_model_fits'] else 'NO'} | {'yes' if c['bc_identical'] else 'NO'} |")
    shas = sorted({(env, r["expert_sha256"][:8], r["behaviour_sha256"][:8]) for env, arms in rows.items() for r in arms.values()})
    out += ["", "Datasets (sha256 prefixes, expert / behaviour): " + "; ".join(f"{e} {x} / {b}" for e, x, b in shas) + ".",
            "", f"Assembled by `{cmd}`; each arm's own command is in model_step.json."]
    return "\n".join(out) + "\n"


def main() -> None:
    from mboil_jax.util import provenance
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["hopper", "walker2d"])
    p.add_argument("--seeds", nargs="+", type=int, default=[10, 11, 12])
    p.add_argument("--preset", default="quick")
    p.add_argument("--train-args", default="", help="further trainer arguments, one string")
    args = p.parse_args()
    t0 = time.time()
    rows, cmps = {}, []
    for env in args.envs:
        rows[env] = {st: arm_row(run_arm(env, st, args.seeds, args.preset, args.train_args.split())) for st in STEPS}
        cmps.append(compare(env, rows[env]))
        print(json.dumps(cmps[-1]), flush=True)
    rec = provenance.record(t0, "python experiments/model_step.py")
    atomic_write_json(os.path.join(RESULTS, "model_step.json"), {"arms": rows, "comparisons": cmps, **rec})
    atomic_write_text(os.path.join(RESULTS, "model_step.md"), markdown(rows, cmps, rec["command"]))


if __name__ == "__main__":
    main()
