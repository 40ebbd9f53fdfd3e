"""BC by how the expert demonstrations were recorded: sampled actions (the SAC demonstrator's,
dataset kind ``expert``, the default) against deterministic ones (``expert_det``).

For every task, trajectory count and demonstration kind: the trainer's BC (same actor, the
``--bc-steps`` budget, seeds vmapped, seed s given ``select_trajectories(expert, n, s)`` as the
trainer does) evaluated on the trainer's final-evaluation start states in C MuJoCo. Scores are
normalised three ways: by the shipped manifest's references (the tables' score today), with the
expert reference replaced by the mean return of the expert dataset the demonstrations come from,
and by D4RL's references (``evaluate.D4RL_REF``).

    python experiments/bc_demos.py [--envs halfcheetah] [--trajs 10] [--demos sampled deterministic] [--seeds 20]

Writes experiments/results/bc_demos.{json,md} (rows are merged into what is there, so tasks can
run in separate invocations; each row keeps its own command, commit, hardware and wall time).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from common import RESULTS  # noqa: E402

KIND = {"sampled": "expert", "deterministic": "expert_det"}


def scaled_demonstrations(env: str, scale: float):
    """50 expert episodes with sampled actions a = tanh(mean + scale * std * eps): the expert's
    own noise (scale 1, as dataset kind ``expert``, but not cached) or a noisier demonstrator."""
    from mboil_jax.data.generate import action_noise, collect
    from mboil_jax.expert.policies import load_manifest, load_policy_file

    pol = load_policy_file(env, load_manifest(env)["expert"]["file"])
    rng = np.random.default_rng([0, 5])

    def act(o, r):
        mean, log_std = pol.mean_logstd(o)
        return np.tanh(mean + scale * np.exp(log_std) * r.standard_normal(mean.shape))

    ds = collect(env, act, None, rng, num_envs=50, episodes=50)
    ds.meta = {"kind": f"expert sampled, std x {scale}", "action_noise": action_noise(pol, ds)}
    return ds, f"in memory: 50 episodes, sampled actions with the policy std x {scale}"


def trainer_bc(expert, n: int, seeds: list[int], bc_steps: int):
    """The trainer's BC (same actor, ``bc_steps``, seeds vmapped), seed s on
    ``select_trajectories(expert, n, s)``: (subsets, stacked params, ``act_fn(params [S, ...],
    obs [S, K, d]) -> [S, K, a]``, the mean action, jitted)."""
    import jax

    from mboil_jax.data import select_trajectories
    from mboil_jax.method.bc import train_bc_seeds
    from mboil_jax.method.ppo import ActorCritic, PolicyConfig
    from mboil_jax.run.config import TrainConfig

    subsets = [select_trajectories(expert, n, s) for s in seeds]
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    ac = ActorCritic(d, a, PolicyConfig(std_init=TrainConfig.policy_std))  # the trainer's actor (BC evaluates its mean)
    params, _ = train_bc_seeds(ac, subsets, seeds, bc_steps)
    return subsets, params, jax.jit(jax.vmap(ac.act_deterministic))


def measure(env: str, n: int, demos: str, seeds: list[int], bc_steps: int, episodes: int, data_dir,
            std_scale: float = 1.0) -> dict:
    from mboil_jax.data.generate import ensure_dataset, episode_returns
    from mboil_jax.run.evaluate import D4RL_REF, evaluate_seeds, normalise, reference_returns
    from mboil_jax.util.provenance import record

    t0 = time.time()
    if std_scale == 1.0:
        expert, path = ensure_dataset(env, KIND[demos], None, 0, data_dir, progress=False)
    elif demos == "sampled":
        expert, path = scaled_demonstrations(env, std_scale)
    else:
        raise SystemExit("--std-scale applies to sampled demonstrations only")
    _, params, act_fn = trainer_bc(expert, n, seeds, bc_steps)
    rets = evaluate_seeds(env, act_fn, params, len(seeds), episodes, seed=123).mean(1)
    ref = reference_returns(env)
    data_expert = float(episode_returns(expert).mean())
    by = {"manifest": normalise(rets, ref), "dataset_expert": normalise(rets, (ref[0], data_expert)),
          "d4rl": normalise(rets, D4RL_REF[env])}
    return {"env": env, "expert_trajs": n, "demos": demos, "std_scale": std_scale, "seeds": seeds, "returns": rets.tolist(),
            "scores": {k: v.tolist() for k, v in by.items()},
            "mean": {k: float(v.mean()) for k, v in by.items()}, "std": {k: float(v.std()) for k, v in by.items()},
            "references": {"random": ref[0], "manifest_expert": ref[1], "dataset_expert": data_expert,
                           "d4rl": list(D4RL_REF[env])},
            "expert_data": path, "expert_sha256": expert.checksum(), "action_noise": expert.meta.get("action_noise"),
            "bc_steps": bc_steps, "eval_episodes": episodes,
            **record(t0, "python experiments/bc_demos.py")}


def write(rows: list[dict], out_dir: str) -> None:
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    rows = sorted(rows, key=lambda r: (r["env"], r["expert_trajs"], r["demos"], r.get("std_scale", 1.0)))
    atomic_write_json(os.path.join(out_dir, "bc_demos.json"), rows)
    md = ["# BC by demonstration kind", "",
          "Normalised score, mean ± std over seeds: by the manifest's references (the tables' score), with "
          "the expert reference set to the demonstrations' own mean return, and by D4RL's references.", "",
          "| env | trajectories | demonstrations (policy std scale) | action std (executed - tanh(mean)) | manifest | "
          "dataset expert | D4RL | seeds |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        noise = r.get("action_noise") or {}
        dev = noise.get("executed_minus_deterministic_std")
        cells = [f"{r['mean'][k]:.3f} ± {r['std'][k]:.3f}" for k in ("manifest", "dataset_expert", "d4rl")]
        scale = r.get("std_scale", 1.0)
        md.append(f"| {r['env']} | {r['expert_trajs']} | {r['demos']}{'' if scale == 1.0 else f' (x {scale})'} | "
                  f"{'-' if dev is None else f'{np.mean(dev):.3f}'} | " + " | ".join(cells) + f" | {len(r['seeds'])} |")
    md += ["", "Runs:", ""]
    md += [f"* {r['env']} e{r['expert_trajs']} {r['demos']} x {r.get('std_scale', 1.0)}: {r['device']}, commit {str(r['commit'])[:12]}, "
           f"{r['wall_s']} s, expert data {r['expert_sha256'][:10]} (dataset expert return "
           f"{r['references']['dataset_expert']:.0f}), BC {r['bc_steps']} steps, {r['eval_episodes']} evaluation "
           f"episodes, `{r['command']}`" for r in rows]
    atomic_write_text(os.path.join(out_dir, "bc_demos.md"), "\n".join(md) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="*", default=["hopper", "halfcheetah", "walker2d"])
    ap.add_argument("--trajs", nargs="*", type=int, default=[1, 3, 10, 30])
    ap.add_argument("--demos", nargs="*", default=["sampled", "deterministic"], choices=list(KIND))
    ap.add_argument("--seeds", type=int, default=20, help="seeds 0 .. N-1")
    ap.add_argument("--bc-steps", type=int, default=20000, help="the trainer's default --bc-steps")
    ap.add_argument("--episodes", type=int, default=50, help="evaluation episodes per seed (the trainer's final 50)")
    ap.add_argument("--std-scale", type=float, default=1.0,
                    help="sampled demonstrations with the expert's std times this (1: the dataset kind 'expert')")
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--out-dir", default=RESULTS, help="folder for bc_demos.{json,md}")
    args = ap.parse_args()
    path = os.path.join(args.out_dir, "bc_demos.json")
    rows = json.load(open(path)) if os.path.exists(path) else []
    for env in args.envs:
        for n in args.trajs:
            for demos in args.demos:
                r = measure(env, n, demos, list(range(args.seeds)), args.bc_steps, args.episodes, args.data_dir,
                            args.std_scale)
                key = (env, n, demos, args.std_scale)
                rows = [x for x in rows
                        if (x["env"], x["expert_trajs"], x["demos"], x.get("std_scale", 1.0)) != key] + [r]
                write(rows, args.out_dir)
                print(f"{env} e{n} {demos} x {args.std_scale}: {r['mean']['manifest']:.3f} ± {r['std']['manifest']:.3f} "
                      f"({r['wall_s']} s)", flush=True)


if __name__ == "__main__":
    main()
