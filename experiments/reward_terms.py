"""Does the uncertainty penalty swamp the discriminator? The per-sample spread of the two
terms of Algorithm 2's PPO reward, score - lambda * U / U_ref, along the model rollouts.

PPO ranks rollouts by their returns: what steers the policy is how much each term varies
between samples, not its mean. ``tune_alg2.py`` keeps, per run and evaluation chunk (the
chunk's last epoch, over its N x H model-rollout steps; algorithms.reward_term_metrics):
the mean and standard deviation per step of score = sigmoid(f(s')) and of the penalty
lambda * U / U_ref, their correlation, and the standard deviation across rollouts of each
term's sum over the rollout. This tabulates them per lambda and chunk (mean over seeds)
beside the mean reward, the fraction of model rollouts that end on the task's fall rule,
U / U_ref and the true-env score, one section per record, and writes ``<out>.json`` and
``<out>.md``:

    python experiments/tune_alg2.py --env hopper --preset quick --epochs 100 --eval-every 25 \\
        --penalty aleatoric --penalty-coefs 0 0.2 0.5 --policy-stds 0.3 --seeds 10 \\
        --model-finetune-lanes --expert-demos deterministic --out FILE
    python experiments/reward_terms.py --tune FILE [FILE ...] [--out results/reward_terms]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
TERMS = ("disc_score_mean", "disc_score_std", "penalty_mean", "penalty_std", "score_penalty_corr",
         "rollout_score_std", "rollout_penalty_std", "reward_mean", "terminated_frac")


def per_lambda(tune: dict) -> dict:
    """Per lambda, the mean over seeds of each term statistic per chunk, U / U_ref, the
    true-env score per chunk and the final score."""
    from select_penalty import chunk_means

    return chunk_means(tune, TERMS)


def record(path: str) -> dict:
    with open(path) as f:
        tune = json.load(f)
    cfg = tune["config"]
    return {"env": cfg["env"], "seeds": cfg["seeds"], "epochs": cfg["epochs"], "preset": cfg.get("preset"),
            "penalty": cfg.get("penalty"), "model_terminate": cfg.get("model_terminate", True),
            "eval_epochs": tune.get("eval_epochs"), "lambda": per_lambda(tune), "bc_scores": tune["bc_scores"],
            "source": os.path.basename(path), "tune": {k: tune[k] for k in ("command", "commit", "device", "wall_s")}}


def section(r: dict) -> list[str]:
    lines = [f"## {r['env']}, penalty {r['penalty']}, seeds {r['seeds']}, {r['preset']} preset, {r['epochs']} epochs"
             f"{'' if r['model_terminate'] else ', no model termination'}", "",
             "| lambda | epoch | score mean | score std | penalty mean | penalty std | corr | rollout score std | "
             "rollout penalty std | ratio | reward mean | terminated | U / U_ref | true-env score |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lam, d in sorted(r["lambda"].items(), key=lambda kv: float(kv[0])):
        for i, ep in enumerate(r["eval_epochs"] or range(len(d["eval_score"]))):
            rs, rp = d["rollout_score_std"][i], d["rollout_penalty_std"][i]
            ratio = f"{rp / rs:.2f}" if rs > 0 else "-"
            lines.append(f"| {float(lam):g} | {ep} | {d['disc_score_mean'][i]:.3f} | {d['disc_score_std'][i]:.3f} | "
                         f"{d['penalty_mean'][i]:.3f} | {d['penalty_std'][i]:.3f} | {d['score_penalty_corr'][i]:+.2f} | "
                         f"{rs:.3f} | {rp:.3f} | {ratio} | {d['reward_mean'][i]:+.3f} | {d['terminated_frac'][i]:.3f} | "
                         f"{d['u_over_ref'][i]:.2f} | {d['eval_score'][i]:.3f} |")
        lines.append(f"| {float(lam):g} | final | | | | | | | | | | | | {d['final_score'][0]:.3f} |")
    t = r["tune"]
    return lines + ["", f"Run ({r['source']}): {t['device']}, commit {t['commit'][:12]}, {t['wall_s']} s, `{t['command']}`.", ""]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tune", required=True, nargs="+", help="tune_alg2.py records")
    p.add_argument("--out", default=os.path.join(HERE, "results", "reward_terms"))
    args = p.parse_args(argv)
    sys.path.insert(0, os.path.dirname(HERE))
    from mboil_jax.util import provenance
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    t0 = time.time()
    recs = [record(path) for path in args.tune]
    rec = {"records": recs,
           "command": " ".join(["python experiments/reward_terms.py", *(sys.argv[1:] if argv is None else argv)]),
           "commit": provenance.git_commit(), "device": provenance.device_name(), "wall_s": round(time.time() - t0, 1)}
    atomic_write_json(args.out + ".json", rec)
    lines = ["# The two terms of the PPO reward along the model rollouts", "",
             "Reward = score - penalty, score = sigmoid(f(s')), penalty = lambda * U / U_ref. Per lambda and "
             "evaluation chunk (the chunk's last epoch, over its N x H model-rollout steps; mean over seeds): each "
             "term's mean and standard deviation per step, their correlation per step, the standard deviation "
             "across rollouts of each term's sum over the rollout (what PPO's returns see) with their ratio "
             "(penalty / score), the mean reward, the fraction of model rollouts that end on the task's fall rule, "
             "U / U_ref, and the policy's true-env score.", ""]
    for r in recs:
        lines += section(r)
    lines.append(f"Assembled by `{rec['command']}`, commit {rec['commit'][:12]}, {rec['device']}.")
    atomic_write_text(args.out + ".md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return rec


if __name__ == "__main__":
    main()
