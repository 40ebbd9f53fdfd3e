"""Why Table 2's start-state modes score as they do: how much of each trained policy's own
true-env episode lies where its model rollouts could have trained it.

A policy trained with H-step model rollouts from a start pool sees (at most) states within H
steps of that pool. For each Table 2 cell (alg2 w, 3 trajectories, its exported policy, every
seed) this runs the policy's true-env episodes (C MuJoCo, the mean action) and measures, per
visited state, the distance to the nearest state of the mode's *reach*, the dataset states at
most H steps after a pool state:

* initial: the behaviour data's first H states of every episode (the pool is its episode starts);
* expert: the seed's 3 expert trajectories (the pool is all their states);
* behaviour: the behaviour data's states (a uniform subsample of ``--pool-size`` rows);
* arbitrary: the pool is uniform in the data's bounding box, so no data states bound the reach;
  measured is whether a visited state lies inside that box.

Distances are in units of the behaviour data's per-dimension std. A state is *covered* when its
distance is at most the support radius, the 99th percentile of the distance from held-out
behaviour states to the behaviour subsample (the same radius for every mode of a task). Per
episode: the covered fraction of its steps, the first step it stays uncovered for 10 steps in a
row ("left"), and its normalised return; per task, Spearman's rho between the covered fraction
and the return over all episodes of the initial / expert / behaviour modes (does an episode
that stays where training reached score higher?).

    python experiments/start_coverage.py [--envs hopper walker2d halfcheetah] [--episodes 5]

Needs the exported policies (experiments/results/policies/<cell>.npz) and the cells' records;
writes experiments/results/start_coverage.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bc_drift import LEAVE_RUN, first_sustained, nearest_distance  # noqa: E402
from common import CELLS, RESULTS, record_name  # noqa: E402
from table2 import STARTS, cells  # noqa: E402

POOL_SIZE = 50_000
SUPPORT_PCT = 99


def reach(mode: str, behaviour, subset, horizon: int, rng) -> np.ndarray | None:
    """``[M, d]`` the dataset states at most ``horizon`` steps after a state of ``mode``'s start
    pool (None for 'arbitrary': its pool is a box, not data)."""
    from mboil_jax.data.select import episode_slices

    if mode == "initial":
        rows = np.concatenate([np.arange(a, min(a + horizon, b)) for a, b in episode_slices(behaviour)])
        return behaviour.observations[rows]
    if mode == "expert":
        return subset.observations
    if mode == "behaviour":
        return behaviour.observations[rng.choice(len(behaviour.observations), POOL_SIZE, replace=False)]
    return None


def measure(env: str, episodes: int, data_dir) -> dict:
    import jax

    from mboil_jax.data import select_trajectories
    from mboil_jax.data.generate import ensure_dataset
    from mboil_jax.envs import make_cpu
    from mboil_jax.envs.episodes import run_episodes
    from mboil_jax.run.evaluate import normalise
    from mboil_jax.run.load import exported_policy
    from mboil_jax.run.model_error import spearman
    from mboil_jax.util.provenance import record

    t0 = time.time()
    rng = np.random.default_rng(0)
    modes = {}
    for cell in cells([env], STARTS):
        name = record_name(cell)  # the file the cell's run was recorded as (another cell's, for a shared run)
        rec_path = os.path.join(CELLS, f"{name}.json")
        pol_path = os.path.join(RESULTS, "policies", f"{name}.npz")
        for p in (rec_path, pol_path):
            if not os.path.exists(p):
                raise SystemExit(f"start_coverage: {p} does not exist (run the Table 2 cell and export its policy first)")
        with open(rec_path) as f:
            modes[cell.start_states] = (json.load(f), pol_path)
    rec0 = modes["behaviour"][0]
    behaviour, _ = ensure_dataset(env, "w", None, 0, data_dir, progress=False)
    expert, _ = ensure_dataset(env, "expert", None, 0, data_dir, progress=False)
    for mode, (rec, _) in modes.items():
        for what, ds in (("behaviour_sha256", behaviour), ("expert_sha256", expert)):
            if rec.get(what) and rec[what] != ds.checksum():
                raise SystemExit(f"start_coverage: {env} {mode}: the record's {what} {rec[what][:12]} is not this "
                                 f"machine's dataset ({ds.checksum()[:12]})")
    mu, sd = behaviour.observations.mean(0), behaviour.observations.std(0) + 1e-6
    z = lambda x: (x - mu) / sd  # noqa: E731
    order = rng.permutation(len(behaviour.observations))
    pool_b, held = behaviour.observations[order[:POOL_SIZE]], behaviour.observations[order[POOL_SIZE:POOL_SIZE + 5000]]
    support = float(np.percentile(nearest_distance(z(held), z(pool_b)), SUPPORT_PCT))
    seeds = list(rec0["seeds"])
    S, d = len(seeds), behaviour.observations.shape[1]
    cpu = make_cpu(env, num_envs=episodes)
    out_modes, pairs = {}, []
    try:
        qpos, qvel = cpu.sample_initial_state(np.random.default_rng(123), episodes)
        for mode in STARTS:
            rec, pol_path = modes[mode]
            horizon = int(rec.get("horizon", 10))
            ref = rec["reference_returns"]
            cov, left, rets, lengths = [], [], [], []
            for i, seed in enumerate(rec["seeds"]):
                subset = select_trajectories(expert, rec["expert_trajs"], seed)
                act1 = jax.jit(exported_policy(pol_path, i))
                T = 1000
                obs_log, alive_log = np.zeros((T, episodes, d)), np.zeros((T, episodes), bool)

                def on_step(t, o, acts, res, alive):
                    obs_log[t], alive_log[t] = o, alive

                ep = run_episodes(cpu, lambda o, t: np.asarray(act1(o.astype(np.float32))),
                                  cpu.reset_to(qpos, qvel), on_step=on_step, finite_check="start_coverage")
                flat = obs_log.reshape(-1, d)
                r = reach(mode, behaviour, subset, horizon, rng)
                if r is None:
                    both = np.concatenate([behaviour.observations, subset.observations])
                    lo, hi = both.min(0), both.max(0)
                    covered = ((flat >= lo) & (flat <= hi)).all(1).reshape(T, episodes)
                else:
                    covered = (nearest_distance(z(flat), z(r)) <= support).reshape(T, episodes)
                for e in range(episodes):
                    L = int(alive_log[:, e].sum())
                    cov.append(float(covered[:L, e].mean()))
                    left.append(first_sustained(~covered[:L, e], LEAVE_RUN))
                    lengths.append(L)
                rets += normalise(ep.returns, (ref["random"], ref["expert"])).tolist()
            left_a = np.asarray(left)
            out_modes[mode] = {
                "score_recorded": float(np.mean(rec["scores"])), "episode_scores": rets, "covered_fraction": cov,
                "covered_fraction_p50": float(np.median(cov)), "left_fraction": float((left_a >= 0).mean()),
                "left_step_p50": float(np.median(left_a[left_a >= 0])) if (left_a >= 0).any() else None,
                "episode_length_p50": float(np.median(lengths)), "horizon": horizon,
                "covered_means": "inside the data's bounding box" if mode == "arbitrary" else
                f"within {support:.3f} std units of the mode's reach",
                "record": {k: rec.get(k) for k in ("commit", "device")}}
            if mode != "arbitrary":
                pairs += list(zip(cov, rets))
    finally:
        cpu.close()
    c, s = np.asarray(pairs).T
    return {"env": env, "seeds": seeds, "episodes": episodes, "support_std_units": support,
            "support_percentile": SUPPORT_PCT, "pool_size": POOL_SIZE, "modes": out_modes,
            "spearman_covered_vs_score": spearman(c, s), "n_episodes_ranked": len(pairs),
            "behaviour_sha256": behaviour.checksum(), "expert_sha256": expert.checksum(),
            **record(t0, "python experiments/start_coverage.py")}


def write(rows: list[dict], out_dir: str) -> None:
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    rows = sorted(rows, key=lambda r: r["env"])
    atomic_write_json(os.path.join(out_dir, "start_coverage.json"), rows)
    md = ["# Table 2: where each start mode's policy goes in the true env", "",
          "Per Table 2 cell (alg2 w, 3 trajectories, its exported policy, every seed, the same start states): the "
          "median over episodes of the fraction of an episode's steps that lie within the support radius of the mode's "
          "reach (the dataset states at most H steps after a start-pool state; distances in the behaviour data's "
          f"per-dimension std units, radius = the {SUPPORT_PCT}th percentile of held-out behaviour states' distance to "
          "the behaviour data; arbitrary: inside the data's bounding box), the fraction of episodes that leave it for "
          f"{LEAVE_RUN} steps in a row (median step), and the mean episode score. rho: Spearman's rank correlation of "
          "covered fraction and episode score over every episode of the initial / expert / behaviour modes.", "",
          "| env | mode | recorded score | episodes' score | covered fraction (median) | left (median step) | "
          "episode length (median) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        for mode in STARTS:
            m = r["modes"][mode]
            md.append(f"| {r['env']} | {mode} | {m['score_recorded']:.2f} | {np.mean(m['episode_scores']):.2f} | "
                      f"{m['covered_fraction_p50']:.2f} | {m['left_fraction']:.2f} ({m['left_step_p50']}) | "
                      f"{m['episode_length_p50']:.0f} |")
    md += ["", "| env | rho(covered fraction, score) | episodes | support radius |", "|---|---|---|---|"]
    md += [f"| {r['env']} | {r['spearman_covered_vs_score']:.2f} | {r['n_episodes_ranked']} | {r['support_std_units']:.3f} |"
           for r in rows]
    md += ["", "Runs:", ""]
    md += [f"* {r['env']}: {r['device']}, commit {str(r['commit'])[:12]}, {r['wall_s']} s, seeds {r['seeds']}, "
           f"{r['episodes']} episodes each, behaviour data {r['behaviour_sha256'][:8]}, expert data "
           f"{r['expert_sha256'][:8]}, `{r['command']}`" for r in rows]
    atomic_write_text(os.path.join(out_dir, "start_coverage.md"), "\n".join(md) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="*", default=["hopper", "walker2d", "halfcheetah"])
    ap.add_argument("--episodes", type=int, default=5, help="episodes per seed (the same start states for every mode)")
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--out-dir", default=RESULTS)
    args = ap.parse_args()
    path = os.path.join(args.out_dir, "start_coverage.json")
    rows = json.load(open(path)) if os.path.exists(path) else []
    for env in args.envs:
        r = measure(env, args.episodes, args.data_dir)
        rows = [x for x in rows if x["env"] != env] + [r]
        write(rows, args.out_dir)
        print(f"{env}: rho {r['spearman_covered_vs_score']:.2f}; " + "; ".join(
            f"{m} covered {v['covered_fraction_p50']:.2f} score {np.mean(v['episode_scores']):.2f}"
            for m, v in r["modes"].items()), flush=True)


if __name__ == "__main__":
    main()
