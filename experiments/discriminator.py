"""Does the discriminator do its job? The per-sample discriminator report of
``mboil_jax.diagnose`` for finished Algorithm 2 runs, one row per run.

    python experiments/discriminator.py runs/disc_hopper runs/disc_walker2d [--episodes 10]

For each run directory (seed index 0): its final discriminator's reward sigmoid(f(s)) on half
of the expert episodes the run was not given (the reference), on the other half, and on whole
true-env episodes (C MuJoCo, common initial states) of the run's BC and trained policies, each
also with Gaussian action noise 0.3, and of uniform random actions. Per group: the AUC of the
reference states against the group's (0.5: not separated) and the group's mean return; over
all episodes, the Spearman correlation of an episode's mean reward with its true return.
Writes ``experiments/results/discriminator.{json,md}``; runs already recorded there are kept
(a run directory replaces its own entry).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from experiments.common import RESULTS  # noqa: E402

NAME = "discriminator"


def report_for(run_dir: str, episodes: int, sample_seed: int) -> dict:
    from mboil_jax.diagnose import DiagnoseArgs, discriminator_check, source_from_run
    from mboil_jax.util import provenance

    t0 = time.time()
    src = source_from_run(DiagnoseArgs(run_dir=run_dir))
    rep = discriminator_check(src, episodes, sample_seed)
    if rep is None:
        raise SystemExit(f"{run_dir}: no state discriminator in its checkpoint (a discriminator run is needed)")
    with open(os.path.join(run_dir, "summary.json")) as f:
        s = json.load(f)
    algo = s["algo"]
    rep["run"] = {"run_dir": run_dir, "env": s["env"], "algo": algo, "command": s.get("command"),
                  "commit": s.get("commit"), "device": s.get("device"), "wall_s": s.get("wall_s"),
                  "score": s["results"][algo]["scores"][0], "bc_score": s["results"]["bc"]["scores"][0]}
    rep["provenance"] = {"command": " ".join(["python experiments/discriminator.py"] + sys.argv[1:]),
                         "commit": provenance.git_commit(), "device": provenance.device_name(),
                         "wall_s": round(time.time() - t0, 1)}
    return rep


def markdown(results: dict) -> str:
    out = ["# discriminator", "",
           "Does the discriminator do its job? Per sample, its reward sigmoid(f(s)) on held-out expert states "
           "(half of the expert episodes a run was not given) against the states of whole true-env episodes "
           "(C MuJoCo, common initial states) of the run's policies, with and without Gaussian action noise, and "
           "of uniform random actions (`experiments/discriminator.py`, `mboil_jax.diagnose`'s discriminator "
           "report). AUC: the probability that a held-out expert state scores above a state of the group (0.5: "
           "not separated). rho: Spearman correlation of an episode's mean reward with its true return, over "
           "all episodes (and within the group).", ""]
    for run_dir, rep in results.items():
        r, p = rep["run"], rep["provenance"]
        out += [f"## {r['env']} ({r['algo']}, `{run_dir}`)", "",
                f"Run: `{r['command']}`, commit {str(r['commit'])[:12]}, {r['device']}, {r['wall_s']} s; final "
                f"score {r['score']:.3f} (BC {r['bc_score']:.3f}). Report: commit {str(p['commit'])[:12]}, "
                f"{p['device']}, {p['wall_s']} s, `{p['command']}`.", "",
                f"Episode mean reward vs true return, all {rep['episodes']} episodes: **rho "
                f"{rep['spearman_episode_reward_return']:.2f}**. Reference expert states: reward p10 / p50 / p90 "
                f"{rep['expert_heldout']['p10']:.3f} / {rep['expert_heldout']['p50']:.3f} / "
                f"{rep['expert_heldout']['p90']:.3f} ({rep['reference_episodes']} episodes).", "",
                "| group | episodes | mean return | mean length | reward p10 / p50 / p90 | AUC expert vs group | "
                "rho within |", "|---|---|---|---|---|---|---|"]
        for name, g in sorted(rep["groups"].items(), key=lambda kv: -kv[1]["return_mean"]):
            rho = "" if g["spearman_within"] is None else f"{g['spearman_within']:.2f}"
            out.append(f"| {name} | {g['episodes']} | {g['return_mean']:.1f} | {g['length_mean']:.0f} | "
                       f"{g['p10']:.3f} / {g['p50']:.3f} / {g['p90']:.3f} | {g['auc_expert_vs_group']:.3f} | {rho} |")
        out.append("")
    return "\n".join(out) + "\n"


def main(argv=None) -> dict:
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dirs", nargs="+")
    ap.add_argument("--episodes", type=int, default=10, help="true-env episodes per policy and noise level")
    ap.add_argument("--sample-seed", type=int, default=0)
    ap.add_argument("--results", default=RESULTS, help="folder for discriminator.{json,md}")
    args = ap.parse_args(argv)
    path = os.path.join(args.results, f"{NAME}.json")
    results = json.load(open(path)) if os.path.exists(path) else {}
    for d in args.run_dirs:
        rep = report_for(d, args.episodes, args.sample_seed)
        results[d] = rep
        g = rep["groups"]
        print(d, {k: round(v["auc_expert_vs_group"], 3) for k, v in g.items()},
              "rho", round(rep["spearman_episode_reward_return"], 3), flush=True)
    os.makedirs(args.results, exist_ok=True)
    atomic_write_json(path, results)
    atomic_write_text(os.path.join(args.results, f"{NAME}.md"), markdown(results))
    return results


if __name__ == "__main__":
    main()
