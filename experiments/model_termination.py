"""Does the penalty make falling pay? Model-rollout termination on vs off, per lambda.

With termination on (the default), a model rollout ends where the task's rule (hopper /
walker2d fall) holds on the predicted state, and the critic gets no value after it. The step
reward is score - lambda * U / U_ref with score = sigmoid(f) in (0, 1): wherever the
discriminator scores a state below lambda * U / U_ref the reward is negative, and ending the
rollout early raises the return. The authors' public code never terminates a model rollout
(every rollout runs H steps). This compares the two on paired runs (same seed, expert subset,
model, initial policy and randomness), from two ``tune_alg2.py`` records:

    python experiments/tune_alg2.py --env hopper --preset quick --epochs 100 --eval-every 25 \\
        --penalty aleatoric --penalty-coefs 0 0.2 0.5 --policy-stds 0.3 --seeds 10 \\
        --model-finetune-lanes --expert-demos deterministic [--no-model-terminate] --out FILE
    python experiments/model_termination.py --on ON.json --off OFF.json [--out results/model_termination]

Per lambda and chunk it reports what the model rollouts did (fraction terminated, fraction
of steps before a termination, mean PPO reward, mean score sigmoid(f), U / U_ref) beside the
true-env score, and writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def arm(tune: dict) -> dict:
    """Per lambda, the mean over seeds of each rollout metric per evaluation chunk, and of the final score."""
    from select_penalty import chunk_means

    return chunk_means(tune, ("terminated_frac", "valid_frac", "reward_mean", "disc_score_mean"))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--on", required=True, help="tune_alg2.py record with model termination on (the default)")
    p.add_argument("--off", required=True, help="the same command with --no-model-terminate")
    p.add_argument("--out", default=os.path.join(HERE, "results", "model_termination"))
    args = p.parse_args(argv)
    sys.path.insert(0, os.path.dirname(HERE))
    from mboil_jax.util import provenance
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    t0 = time.time()
    tunes = {}
    for name, path in (("on", args.on), ("off", args.off)):
        with open(path) as f:
            tunes[name] = json.load(f)
        want = name == "on"
        if tunes[name]["config"].get("model_terminate", True) is not want:
            raise SystemExit(f"{path}: config.model_terminate is {tunes[name]['config'].get('model_terminate', True)}, "
                             f"expected {want} for --{name}")
    a, b = (tunes[k]["config"] for k in ("on", "off"))
    same = ("env", "seeds", "preset", "epochs", "penalty", "expert_trajs")
    diff = [k for k in same if a.get(k) != b.get(k)]
    if diff:
        raise SystemExit(f"--on and --off differ in {diff}: the comparison must be paired")
    rec = {"env": a["env"], "seeds": a["seeds"], "epochs": a["epochs"], "preset": a.get("preset"),
           "eval_epochs": tunes["on"].get("eval_epochs"),
           "arms": {k: {"lambda": arm(t), "command": t["command"], "commit": t["commit"], "device": t["device"],
                        "wall_s": t["wall_s"], "bc_scores": t["bc_scores"]} for k, t in tunes.items()},
           "command": " ".join(["python experiments/model_termination.py", *(sys.argv[1:] if argv is None else argv)]),
           "commit": provenance.git_commit(), "device": provenance.device_name(), "wall_s": round(time.time() - t0, 1)}
    atomic_write_json(args.out + ".json", rec)

    lines = [f"# Model-rollout termination and the penalty ({rec['env']}, seeds {rec['seeds']}, {rec['preset']} preset, "
             f"{rec['epochs']} epochs)", "",
             "Per lambda and evaluation chunk (the chunk's last epoch), what the model rollouts did: the fraction "
             "that ended on the task's fall rule, the fraction of their steps before a termination, their mean PPO "
             "reward (score - lambda * U / U_ref) and mean score sigmoid(f), U / U_ref; then the policy's true-env "
             "score (10 episodes per chunk, 50 at the end). Paired runs: the same seed, expert subset, model, "
             "initial policy and randomness in both arms.", "",
             "| termination | lambda | epoch | terminated | steps valid | reward | score sigmoid(f) | U / U_ref | true-env score |",
             "|---|---|---|---|---|---|---|---|---|"]
    for k in ("on", "off"):
        for lam, d in sorted(rec["arms"][k]["lambda"].items(), key=lambda kv: float(kv[0])):
            for i, ep in enumerate(rec["eval_epochs"] or range(len(d["eval_score"]))):
                lines.append(f"| {k} | {float(lam):g} | {ep} | {d['terminated_frac'][i]:.3f} | {d['valid_frac'][i]:.3f} | "
                             f"{d['reward_mean'][i]:+.3f} | {d['disc_score_mean'][i]:.3f} | {d['u_over_ref'][i]:.2f} | "
                             f"{d['eval_score'][i]:.3f} |")
            lines.append(f"| {k} | {float(lam):g} | final | | | | | | {d['final_score'][0]:.3f} |")
    lines += ["", "Runs:"]
    for k in ("on", "off"):
        t = rec["arms"][k]
        lines.append(f"* termination {k}: {t['device']}, commit {t['commit'][:12]}, {t['wall_s']} s, `{t['command']}`")
    lines.append(f"\nAssembled by `{rec['command']}`, commit {rec['commit'][:12]}, {rec['device']}.")
    atomic_write_text(args.out + ".md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return rec


if __name__ == "__main__":
    main()
