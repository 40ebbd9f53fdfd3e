"""Does T_l know the expert's states? The fine-tune on behaviour + expert subset, pooled
against stratified (``--model-finetune-expert-frac``), measured on expert transitions.

With 3 expert trajectories in 1M behaviour transitions the pooled fine-tune draws 0.3% of
every minibatch from the expert subset and its holdout (5,000 random rows) holds about 15
expert rows, so neither its updates nor its early stopping look at the expert's states,
where Algorithm 2's policy is meant to go. For each task, behaviour dataset and tuning seed
(each seed selects its expert subset as ``train`` does) this fits the shared model once
(cached), fine-tunes it per subset with each expert fraction, and reports the elite-mean
one-step error ||mean T_l(s, a) - s'||_2 (state units) on:

* ``expert_heldout``: transitions of the expert episodes the subset does not contain
  (the expert's state distribution, unseen by the fit);
* ``expert_subset``: the subset's own transitions (seen by the fit);
* ``behaviour_heldout``: transitions of a behaviour dataset built with another seed;

and how far the expert inputs lie outside the model's normaliser (the fine-tune keeps the
shared fit's): the share of expert-heldout inputs with some |z| > 4.

    python experiments/finetune_expert.py [--envs hopper walker2d] [--behaviours w] [--fracs 0 0.1 0.25]
        [--seeds 10 11 12] [--model-max-epochs N] [--model-steps-per-epoch N] [--model-finetune-epochs N]

Model settings default to the paper preset's (fits to early stopping: a GPU job); the
``--model-*`` options give shorter fits for a CPU run (the record keeps them). Writes
experiments/results/finetune_expert.{md,json} (rows merged by env, behaviour and settings).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from common import RESULTS  # noqa: E402

HELDOUT = 4000
"""transitions per evaluation set"""


def sample_rows(n_rows: int, idx_pool: np.ndarray, seed) -> np.ndarray:
    return np.random.default_rng(seed).choice(idx_pool, size=min(n_rows, len(idx_pool)), replace=False)


def measure(env: str, behaviour_kind: str, fracs, seeds, n_trajs: int, demos: str, model_args: dict) -> dict:
    from mboil_jax.data import select_trajectories
    from mboil_jax.data.generate import ensure_dataset
    from mboil_jax.envs import get_task
    from mboil_jax.method.dynamics import Dynamics
    from mboil_jax.run import inputs, lane_models
    from mboil_jax.run.config import TrainConfig
    from mboil_jax.run.model_error import per_sample

    base_cfg = TrainConfig(env=env, behaviour=behaviour_kind, expert_trajs=n_trajs, seeds=tuple(seeds), expert_demos=demos,
                           preset="paper", progress=False, model_finetune_lanes=True, **model_args).resolved()
    inputs.validate(base_cfg)
    expert, behaviour, expert_path, behaviour_path = inputs.load_data(base_cfg)
    held, _ = ensure_dataset(env, behaviour_kind, 56_000, 1, base_cfg.data_dir, progress=False)
    subsets = [select_trajectories(expert, n_trajs, s) for s in seeds]
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    h_idx = sample_rows(HELDOUT, np.arange(len(held.observations)), [0, 2])
    rows = []
    for frac in fracs:
        cfg = dataclasses.replace(base_cfg, model_finetune_expert_frac=float(frac))
        dyn = Dynamics(d, a, lane_models.dynamics_config(cfg), task=get_task(env))
        t0 = time.time()
        models, fits = lane_models.fit_lane_models(cfg, dyn, behaviour, subsets, say=lambda m: print(m, file=sys.stderr))
        fit_wall = round(time.time() - t0, 1)
        per_seed = []
        for seed, sub, model, fit in zip(seeds, subsets, models, fits):
            own = np.isin(expert.episode, np.asarray(sub.meta["selected_episodes"]))
            e_idx = sample_rows(HELDOUT, np.flatnonzero(~own), [0, 4, seed])
            s_idx = sample_rows(HELDOUT, np.flatnonzero(own), [0, 5, seed])
            sets = {"expert_heldout": (expert, e_idx), "expert_subset": (expert, s_idx), "behaviour_heldout": (held, h_idx)}
            err = {}
            for name, (ds, idx) in sets.items():
                r = per_sample(dyn, model, ds.observations[idx], ds.actions[idx], ds.next_observations[idx],
                               estimators=(cfg.penalty,))
                err[name] = {"mean": float(r["error"].mean()), "median": float(np.median(r["error"]))}
            x = np.concatenate([expert.observations[e_idx], expert.actions[e_idx]], -1)
            z = (x - np.asarray(model.norm.in_mean)) / np.asarray(model.norm.in_std)
            per_seed.append({"seed": seed, "error": err, "outside_z4": float((np.abs(z) > 4).any(-1).mean()),
                             "fit": {k: fit.get(k) for k in ("epochs", "stop", "grad_steps", "holdout_mse_elites")}})
        summary = {name: {"mean": float(np.mean([p["error"][name]["mean"] for p in per_seed])),
                          "std": float(np.std([p["error"][name]["mean"] for p in per_seed]))}
                   for name in per_seed[0]["error"]}
        rows.append({"frac": float(frac), "per_seed": per_seed, "error": summary, "fit_wall_s": fit_wall,
                     "shared_fit": fits[0].get("shared_fit")})
        print(env, behaviour_kind, "frac", frac, {k: round(v["mean"], 4) for k, v in summary.items()}, flush=True)
    return {"env": env, "behaviour": behaviour_kind, "expert_trajs": n_trajs, "expert_demos": demos, "seeds": list(seeds),
            "model_args": model_args, "expert_data": expert_path, "behaviour_data": behaviour_path,
            "expert_sha256": expert.checksum()[:16], "behaviour_sha256": behaviour.checksum()[:16], "rows": rows}


def markdown(records: list[dict]) -> str:
    lines = ["# Fine-tune on behaviour + expert subset: pooled vs stratified", "",
             "Elite-mean one-step error ||mean T_l(s, a) - s'||_2 in state units, mean over the tuning seeds' "
             "subsets (± std over seeds). expert fraction 0: the pooled fine-tune; > 0: that share of every "
             "minibatch from the subset's rows, and a holdout of their own for early stopping. "
             "outside z>4: expert-heldout inputs with some normalised coordinate beyond 4 under the model's "
             "normaliser (the shared fit's).", ""]
    for rec in records:
        ma = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in rec["model_args"].items()) or "paper preset"
        lines += [f"## {rec['env']}, behaviour {rec['behaviour']}, {rec['expert_trajs']} trajectories "
                  f"({rec['expert_demos']}), seeds {rec['seeds']}, model: {ma}", "",
                  "| expert fraction | expert held-out | expert subset (seen) | behaviour held-out | outside z>4 | "
                  "fine-tune epochs (stop) | fit s |", "|---|---|---|---|---|---|---|"]
        for r in rec["rows"]:
            e = r["error"]
            fits = ", ".join(f"{p['fit']['epochs']} ({p['fit']['stop']})" for p in r["per_seed"])
            z4 = np.mean([p["outside_z4"] for p in r["per_seed"]])
            lines.append(f"| {r['frac']:g} | {e['expert_heldout']['mean']:.4f} ± {e['expert_heldout']['std']:.4f} | "
                         f"{e['expert_subset']['mean']:.4f} ± {e['expert_subset']['std']:.4f} | "
                         f"{e['behaviour_heldout']['mean']:.4f} ± {e['behaviour_heldout']['std']:.4f} | {z4:.3f} | "
                         f"{fits} | {r['fit_wall_s']} |")
        lines += ["", f"Run: `{rec['command']}`, commit {rec['commit']}, {rec['device']}, {rec['wall_s']} s; "
                      f"expert data {rec['expert_sha256'][:10]}, behaviour data {rec['behaviour_sha256'][:10]}.", ""]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", nargs="+", default=["hopper", "walker2d"])
    ap.add_argument("--behaviours", nargs="+", default=["w"], choices=["w", "n"])
    ap.add_argument("--fracs", nargs="+", type=float, default=[0.0, 0.1, 0.25])
    ap.add_argument("--seeds", nargs="+", type=int, default=[10, 11, 12], help="tuning seeds (not the reported 0-4)")
    ap.add_argument("--trajs", type=int, default=3)
    ap.add_argument("--demos", default="sampled", choices=["sampled", "deterministic"])
    for name in ("model_max_epochs", "model_steps_per_epoch", "model_finetune_epochs", "model_min_steps_per_epoch"):
        ap.add_argument("--" + name.replace("_", "-"), type=int, default=None)
    args = ap.parse_args(argv)
    model_args = {k: getattr(args, k) for k in ("model_max_epochs", "model_steps_per_epoch", "model_finetune_epochs",
                                                "model_min_steps_per_epoch") if getattr(args, k) is not None}
    from mboil_jax.util.io import atomic_write_json, atomic_write_text
    from mboil_jax.util.provenance import record

    path = os.path.join(RESULTS, "finetune_expert.json")
    records = json.load(open(path)) if os.path.exists(path) else []
    for env in args.envs:
        for beh in args.behaviours:
            t0 = time.time()
            rec = measure(env, beh, args.fracs, args.seeds, args.trajs, args.demos, model_args)
            rec.update(record(t0, "python experiments/finetune_expert.py"))
            same = lambda r: (r["env"], r["behaviour"], r["expert_trajs"], r["expert_demos"], r["model_args"]) == (  # noqa: E731
                rec["env"], rec["behaviour"], rec["expert_trajs"], rec["expert_demos"], rec["model_args"])
            records = [r for r in records if not same(r)] + [rec]
            atomic_write_json(path, records)
            atomic_write_text(os.path.join(RESULTS, "finetune_expert.md"), markdown(records))


if __name__ == "__main__":
    main()
