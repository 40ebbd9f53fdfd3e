"""Does U track T_l's true error on every task? The per-sample uncertainty report of
``mboil_jax.diagnose`` for each env, one model configuration (a *variant*) per invocation.

    python experiments/uncertainty.py --variant default
    python experiments/uncertainty.py --variant learned-30ep --model-logvar-bounds learned \\
        --model-max-epochs 30 --model-finetune-epochs 3

For each env: the model train fits for (env, w, 3 expert trajectories, seed 0) (from the
model cache, fitted first if absent); the BC and Algorithm 2 policies of that seed from
``experiments/results/policies/<env>-alg2-w-e3-behaviour-h10.npz`` (BC trained here if the
file is absent); their true-env rollouts (H = 25) from 256 behaviour states, and uniform
random actions from the same states. Writes ``experiments/results/uncertainty.{json,md}`` and
``uncertainty_<variant>_<env>.png`` (U against the true error, per sample);
variants already recorded there are kept (a run replaces only its own variant's entries).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from experiments.common import RESULTS

POLICIES = os.path.join(RESULTS, "policies")
NAME = "uncertainty"


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", default="default", help="name of this model configuration in the results")
    ap.add_argument("--envs", nargs="*", default=["hopper", "halfcheetah", "walker2d"])
    ap.add_argument("--expert-trajs", type=int, default=3)
    ap.add_argument("--expert-demos", default="deterministic", choices=["sampled", "deterministic"],
                    help="the expert dataset (train's --expert-demos); deterministic, as the Table 1 cells whose "
                    "exported alg2 policies the report measures were trained")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--model-max-epochs", type=int, default=None)
    ap.add_argument("--model-finetune-epochs", type=int, default=None)
    ap.add_argument("--model-logvar-bounds", default="fixed", choices=["fixed", "learned"])
    ap.add_argument("--model-logvar-min", type=float, default=-20.0)
    ap.add_argument("--model-lr", type=float, default=None, help="train's --model-lr (default: train's)")
    ap.add_argument("--model-batch", type=int, default=None, help="train's --model-batch (default: train's)")
    ap.add_argument("--penalty", default=None, help="the estimator the acceptance checks (default: train's)")
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--check-horizon", type=int, default=25)
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--results", default=RESULTS, help="folder for uncertainty.{json,md,png}")
    return ap.parse_args(argv)


def report_for(env: str, args) -> dict:
    from mboil_jax.diagnose import DiagnoseArgs, source_from_setting, uncertainty_report
    from mboil_jax.util import provenance
    from mboil_jax.util.provenance import git_commit

    t0 = time.time()
    policy_file = os.path.join(POLICIES, f"{env}-alg2-w-e{args.expert_trajs}-behaviour-h10.npz")
    da = DiagnoseArgs(env=env, behaviour="w", expert_trajs=args.expert_trajs, expert_demos=args.expert_demos,
                      seed=args.seed, preset=args.preset,
                      model_max_epochs=args.model_max_epochs, model_finetune_epochs=args.model_finetune_epochs,
                      model_logvar_bounds=args.model_logvar_bounds, model_logvar_min=args.model_logvar_min,
                      model_lr=args.model_lr, model_batch=args.model_batch, penalty=args.penalty,
                      policy_file=policy_file if os.path.exists(policy_file) else None, n=args.n,
                      check_horizon=args.check_horizon, data_dir=args.data_dir)
    src = source_from_setting(da)
    t_model = time.time() - t0
    rep = uncertainty_report(src, da.n, da.check_horizon, da.sample_seed, da.data_dir)
    rep["title"] = f"{env} ({args.variant})"
    rep["model"] = {"holdout_mse": [float(x) for x in src.model.holdout_mse],
                    "elites": [int(x) for x in src.model.elites]}
    rep["policy_file"] = os.path.relpath(policy_file, os.path.dirname(RESULTS)) if da.policy_file else None
    rep["provenance"] = {"command": " ".join(["python experiments/uncertainty.py"] + sys.argv[1:]),
                         "commit": git_commit(), "device": provenance.device_name(),
                         "model_s": round(t_model, 1), "wall_s": round(time.time() - t0, 1)}
    return rep


def markdown(results: dict) -> str:
    out = ["# uncertainty", "",
           "Does U(s, a) rank T_l's true one-step error ||mean_elites T_l(s, a) - s'||_2? Per sample, on "
           "true-env transitions (C MuJoCo) from 256 behaviour states restored from qpos/qvel, "
           "`experiments/uncertainty.py` (`mboil_jax.diagnose`'s uncertainty report). rho: Spearman rank "
           "correlation of U with the error; p90/p10 of U; bound: the largest fraction of inputs, over output "
           "dimensions and elites, whose log-variance is within 0.1 of a bound.", ""]
    for variant, reps in results.items():
        out += [f"## variant `{variant}`", ""]
        for env, rep in reps.items():
            acc = rep["acceptance"]
            prov = rep["provenance"]
            out += [f"### {env}", "",
                    f"{prov['device']}, commit {prov['commit']}, {prov['wall_s']} s (model {prov['model_s']} s); "
                    f"`{prov['command']}`", "",
                    f"Default estimator `{acc['estimator']}` on the BC policy's states: rho {acc['spearman']:.2f}, "
                    f"p90/p10 {acc['p90_p10']:.2f}, median U random actions {acc['median_random_actions']:.4g} vs "
                    f"held-out behaviour {acc['median_behaviour_heldout']:.4g}, max bound fraction "
                    f"{acc['max_bound_fraction']:.2f}: **{'all bars met' if acc['all'] else 'not met: ' + ', '.join(k for k, v in acc['checks'].items() if not v)}**.",
                    ""]
            pols = list(rep["policies"])
            out += ["| estimator | " + " | ".join(f"{p}: rho / p10 / p50 / p90 (p90/p10)" for p in pols) + " |",
                    "|---|" + "---|" * len(pols)]
            for k in rep["estimators"]:
                cells = []
                for p in pols:
                    u = rep["policies"][p]["u"][k]
                    cells.append(f"{u['spearman']:.2f} / {u['p10']:.3g} / {u['p50']:.3g} / {u['p90']:.3g} "
                                 f"({u['p90_p10']:.2f})")
                out.append(f"| {k} | " + " | ".join(cells) + " |")
            out.append("| true error p10 / p50 / p90 | " + " | ".join(
                f"{rep['policies'][p]['error']['p10']:.3g} / {rep['policies'][p]['error']['p50']:.3g} / "
                f"{rep['policies'][p]['error']['p90']:.3g}" for p in pols) + " |")
            out.append("| log-variance at a bound: max fraction (dims > 1/2) | " + " | ".join(
                f"{rep['policies'][p]['bounds']['max_fraction']:.2f} ({rep['policies'][p]['bounds']['dims_over_half']})"
                for p in pols) + " |")
            out += ["", "Median U (rho with the error) on transition sets:", "",
                    "| estimator | held-out behaviour | same states, random actions | held-out expert |", "|---|---|---|---|"]
            for k in rep["estimators"]:
                out.append(f"| {k} | " + " | ".join(
                    f"{rep['sets'][s]['u'][k]['p50']:.4g} ({rep['sets'][s]['u'][k]['spearman']:.2f})"
                    for s in ("behaviour_heldout", "behaviour_states_random_actions", "expert_heldout")) + " |")
            b = rep["policies"]["bc"]["bounds"]
            out += ["", f"Log-variance bounds (mean over elites and dims): max_logvar {b['max_logvar_mean']:.2f}, "
                    f"min_logvar {b['min_logvar_mean']:.2f}; per output dimension, the fraction of the BC states "
                    "at the upper / lower bound: " + ", ".join(
                        f"{u:.2f}/{lo:.2f}" for u, lo in zip(b["upper_per_dim"], b["lower_per_dim"])), ""]
    return "\n".join(out) + "\n"


def main(argv=None) -> dict:
    import json

    from mboil_jax.diagnose import plot_uncertainty
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    args = parse(argv)
    path = os.path.join(args.results, f"{NAME}.json")
    os.makedirs(args.results, exist_ok=True)
    results = {}
    if os.path.exists(path):
        with open(path) as f:
            results = json.load(f)
    for env in args.envs:
        rep = report_for(env, args)
        plot_uncertainty([rep], os.path.join(args.results, f"{NAME}_{args.variant}_{env}.png"))
        results.setdefault(args.variant, {})[env] = {k: v for k, v in rep.items() if k != "samples"}
        atomic_write_json(path, results)  # after each env: a run cut off keeps what it measured
        atomic_write_text(os.path.join(args.results, f"{NAME}.md"), markdown(results))
        acc = rep["acceptance"]
        print(f"{env} [{args.variant}]: rho {acc['spearman']:.3f}, p90/p10 {acc['p90_p10']:.2f}, random "
              f"{acc['median_random_actions']:.4g} vs behaviour {acc['median_behaviour_heldout']:.4g}, bound "
              f"{acc['max_bound_fraction']:.2f}: {'met' if acc['all'] else 'NOT met'}", flush=True)
    return results


if __name__ == "__main__":
    main()
