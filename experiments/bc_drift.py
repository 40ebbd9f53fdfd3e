"""Where BC's episodes go wrong: per-step action error against the expert and distance from
the demonstrations, along BC's own true-env episodes.

For every task: the trainer's BC (same actor, ``--bc-steps``, seeds vmapped, seed s given
``select_trajectories(expert, n, s)`` as the trainer does) on the default (sampled) expert
demonstrations. Measured per sample:

* the BC action's error against the expert's clean action ``tanh(mean(s))`` (the shipped
  expert policy queried at the state), ``||a_BC(s) - a_E(s)||_2``: on the BC seed's own
  demonstration states (the fit), on the expert's held-out episodes (generalisation on the
  expert's state distribution) and on the states BC's own episodes visit, by time step;
* each visited state's distance to the nearest demonstration state of that seed, in units
  of the demonstrations' per-dimension std, against the same distance for held-out expert
  states (``support``: the 99th percentile of the latter); the first step an episode stays
  beyond it for 10 steps in a row is when it has left the demonstrations;
* on every task the torso pitch (observation 1, rad): an episode "flips" when |pitch| > pi/2.

    python experiments/bc_drift.py [--envs halfcheetah hopper walker2d] [--trajs 10] [--seeds 5]

Writes experiments/results/bc_drift.{json,md} (rows merged by (env, trajectories, demonstrations));
``--expert-demos deterministic`` measures BC on the mean-action demonstrations instead.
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

from mboil_jax.run.inputs import EXPERT_KIND  # noqa: E402

WINDOWS = ((0, 10), (10, 50), (50, 200), (200, 1000))
LEAVE_RUN = 10  # consecutive steps beyond the support that count as having left it


def nearest_distance(x: np.ndarray, ref: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """``[N]`` Euclidean distance from each row of ``x [N, d]`` to its nearest row of ``ref [M, d]``."""
    rr = (ref * ref).sum(1)
    out = np.empty(len(x))
    for i in range(0, len(x), chunk):
        q = x[i:i + chunk]
        d2 = (q * q).sum(1)[:, None] - 2.0 * q @ ref.T + rr[None]
        out[i:i + chunk] = np.sqrt(np.maximum(d2.min(1), 0.0))
    return out


def first_sustained(flags: np.ndarray, run: int) -> int:
    """First index where ``flags [T]`` holds for ``run`` steps in a row; -1 if never."""
    c = 0
    for t, f in enumerate(flags):
        c = c + 1 if f else 0
        if c == run:
            return t - run + 1
    return -1


def measure(env: str, n: int, seeds: list[int], bc_steps: int, episodes: int, data_dir, demos: str = "sampled") -> dict:
    import jax

    from bc_demos import trainer_bc
    from mboil_jax.data.generate import ensure_dataset, episode_returns
    from mboil_jax.data.select import episode_slices
    from mboil_jax.envs import make_cpu
    from mboil_jax.envs.episodes import run_episodes
    from mboil_jax.expert.policies import load_manifest, load_policy_file
    from mboil_jax.run.evaluate import normalise, reference_returns
    from mboil_jax.util.provenance import record

    t0 = time.time()
    expert, path = ensure_dataset(env, EXPERT_KIND[demos], None, 0, data_dir, progress=False)
    pol = load_policy_file(env, load_manifest(env)["expert"]["file"])
    subsets, params, act_fn = trainer_bc(expert, n, seeds, bc_steps)
    S = len(seeds)
    d, a = expert.observations.shape[1], expert.actions.shape[1]

    def action_error(i, obs):  # ||a_BC(obs) - a_E(obs)||_2 for seed i: obs [K, d] -> [K]
        pi = jax.tree_util.tree_map(lambda x: x[i:i + 1], params)
        bc = np.asarray(act_fn(pi, obs[None].astype(np.float32)))[0]
        return np.linalg.norm(bc - np.clip(pol.act(obs), -1, 1), axis=-1)

    # held-out expert states: the expert dataset's episodes that no seed's subset uses
    used = {e for sub in subsets for e in sub.meta["selected_episodes"]}
    held_idx = [np.arange(*sl) for j, sl in enumerate(episode_slices(expert)) if j not in used]
    if not held_idx:
        raise SystemExit(f"bc_drift: {n} trajectories x {S} seeds use every expert episode; none is held out")
    held = expert.observations[np.concatenate(held_idx)][:5000]

    # per seed, its demonstrations in units of their per-dimension std: z(x) = (x - mu) / sd
    scales = [(sub.observations.mean(0), sub.observations.std(0) + 1e-6) for sub in subsets]
    z_demos = [(sub.observations - mu) / sd for sub, (mu, sd) in zip(subsets, scales)]
    rows_fit = [action_error(i, sub.observations) for i, sub in enumerate(subsets)]
    rows_held = [action_error(i, held) for i in range(S)]
    held_dist = [nearest_distance((held - mu) / sd, z) for (mu, sd), z in zip(scales, z_demos)]
    support = [float(np.percentile(hd, 99)) for hd in held_dist]

    # BC's own episodes: every seed on the same start states
    cpu = make_cpu(env, num_envs=S * episodes)
    T = 1000
    obs_log = np.full((T, S * episodes, d), np.nan)
    alive_log = np.zeros((T, S * episodes), bool)
    try:
        qpos, qvel = cpu.sample_initial_state(np.random.default_rng(123), episodes)
        obs0 = cpu.reset_to(np.tile(qpos, (S, 1)), np.tile(qvel, (S, 1)))

        def act(o, t):
            return np.asarray(act_fn(params, o.reshape(S, episodes, d).astype(np.float32))).reshape(S * episodes, a)

        def on_step(t, o, acts, res, alive):
            obs_log[t] = o
            alive_log[t] = alive

        ep = run_episodes(cpu, act, obs0, on_step=on_step, finite_check="bc_drift")
    finally:
        cpu.close()
    obs_log = obs_log.reshape(T, S, episodes, d)
    alive_log = alive_log.reshape(T, S, episodes)
    err_by_window = {f"{lo}-{hi}": [] for lo, hi in WINDOWS}
    dist_by_window = {f"{lo}-{hi}": [] for lo, hi in WINDOWS}
    leave, flip = [], []
    for i, ((mu, sd), z_demo) in enumerate(zip(scales, z_demos)):
        o = obs_log[:, i]  # [T, E, d]
        al = alive_log[:, i]
        flat = np.nan_to_num(o.reshape(-1, d))
        err = action_error(i, flat).reshape(T, episodes)
        dist = nearest_distance((flat - mu) / sd, z_demo).reshape(T, episodes)
        for lo, hi in WINDOWS:
            m = al[lo:hi]
            err_by_window[f"{lo}-{hi}"] += err[lo:hi][m].tolist()
            dist_by_window[f"{lo}-{hi}"] += dist[lo:hi][m].tolist()
        for e in range(episodes):
            L = int(al[:, e].sum())
            leave.append(first_sustained(dist[:L, e] > support[i], LEAVE_RUN))
            pitch = np.abs(o[:L, e, 1])
            flip.append(int(np.argmax(pitch > np.pi / 2)) if (pitch > np.pi / 2).any() else -1)
    returns = ep.returns.reshape(S, episodes)
    ref = reference_returns(env)
    data_expert = float(episode_returns(expert).mean())
    leave_a, flip_a = np.array(leave), np.array(flip)

    def q(x):
        x = np.asarray(x, float)
        return {"n": int(x.size), "p10": float(np.percentile(x, 10)), "p50": float(np.percentile(x, 50)),
                "p90": float(np.percentile(x, 90))} if x.size else {"n": 0}

    return {"env": env, "expert_trajs": n, "expert_demos": demos, "seeds": seeds, "episodes": episodes, "bc_steps": bc_steps,
            "score": normalise(returns.mean(1), (ref[0], data_expert)).tolist(),
            "episode_lengths_median": float(np.median(ep.lengths)),
            "action_error": {"demonstrations": q(np.concatenate(rows_fit)), "held_out_expert": q(np.concatenate(rows_held)),
                             **{f"bc_steps_{k}": q(v) for k, v in err_by_window.items()}},
            "distance": {"held_out_expert": q(np.concatenate(held_dist)),
                         **{f"bc_steps_{k}": q(v) for k, v in dist_by_window.items()}},
            "support_p99": support,
            "left_support": {"fraction": float((leave_a >= 0).mean()),
                             "step_p50": float(np.median(leave_a[leave_a >= 0])) if (leave_a >= 0).any() else None},
            "flipped": {"fraction": float((flip_a >= 0).mean()),
                        "step_p50": float(np.median(flip_a[flip_a >= 0])) if (flip_a >= 0).any() else None},
            "expert_data": path, "expert_sha256": expert.checksum(),
            **record(t0, "python experiments/bc_drift.py")}


def row_key(r: dict) -> tuple:
    """Rows are merged by task, trajectory count and demonstrations (a row without the field
    predates the option: sampled)."""
    return r["env"], r["expert_trajs"], r.get("expert_demos", "sampled")


def write(rows: list[dict], out_dir: str) -> None:
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    rows = sorted(rows, key=row_key)
    atomic_write_json(os.path.join(out_dir, "bc_drift.json"), rows)
    md = ["# Where BC's episodes go wrong", "",
          "BC on the expert demonstrations of each row (sampled: the default); per sample, the BC action's error against the "
          "expert's clean action at the same state (median [p10, p90]), and along BC's own true-env episodes the "
          "distance to the nearest demonstration state (per-dimension std units). 'Left' : the episode stayed "
          f"beyond the 99th percentile of held-out expert states' distance for {LEAVE_RUN} steps; 'flipped': "
          "|torso pitch| > pi/2. Score: normalised by the demonstrations' dataset mean return.", "",
          "| env | trajs | demonstrations | score | action error: demos | held-out expert | BC steps " +
          " | ".join(f"{lo}-{hi}" for lo, hi in WINDOWS) + " | distance: held-out expert | BC steps " +
          " | ".join(f"{lo}-{hi}" for lo, hi in WINDOWS) + " | left (median step) | flipped (median step) |",
          "|" + "---|" * (9 + 2 * len(WINDOWS))]

    def f(s):
        return "-" if not s.get("n") else f"{s['p50']:.3f} [{s['p10']:.3f}, {s['p90']:.3f}]"

    for r in rows:
        ae, di = r["action_error"], r["distance"]
        left, fl = r["left_support"], r["flipped"]
        md.append(f"| {r['env']} | {r['expert_trajs']} | {r.get('expert_demos', 'sampled')} | {np.mean(r['score']):.3f} ± {np.std(r['score']):.3f} | "
                  f"{f(ae['demonstrations'])} | {f(ae['held_out_expert'])} | " +
                  " | ".join(f(ae[f'bc_steps_{lo}-{hi}']) for lo, hi in WINDOWS) + f" | {f(di['held_out_expert'])} | " +
                  " | ".join(f(di[f'bc_steps_{lo}-{hi}']) for lo, hi in WINDOWS) +
                  f" | {left['fraction']:.2f} ({left['step_p50']}) | {fl['fraction']:.2f} ({fl['step_p50']}) |")
    md += ["", "Runs:", ""]
    md += [f"* {r['env']} e{r['expert_trajs']} ({r.get('expert_demos', 'sampled')}): {r['device']}, commit {str(r['commit'])[:12]}, {r['wall_s']} s, "
           f"seeds {r['seeds'][0]}-{r['seeds'][-1]}, {r['episodes']} episodes each, BC {r['bc_steps']} steps, "
           f"expert data {r['expert_sha256'][:10]}, `{r['command']}`" for r in rows]
    atomic_write_text(os.path.join(out_dir, "bc_drift.md"), "\n".join(md) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="*", default=["halfcheetah", "hopper", "walker2d"])
    ap.add_argument("--trajs", nargs="*", type=int, default=[10])
    ap.add_argument("--seeds", type=int, default=4, help="seeds 0 .. N-1 (with 10 trajectories, 4 leave 10 of the 50 expert episodes held out)")
    ap.add_argument("--bc-steps", type=int, default=20000, help="the trainer's default --bc-steps")
    ap.add_argument("--episodes", type=int, default=10, help="BC episodes per seed")
    ap.add_argument("--expert-demos", choices=sorted(EXPERT_KIND), default="sampled",
                    help="the expert dataset BC learns from (as train's --expert-demos)")
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--out-dir", default=RESULTS)
    args = ap.parse_args()
    path = os.path.join(args.out_dir, "bc_drift.json")
    rows = json.load(open(path)) if os.path.exists(path) else []
    for env in args.envs:
        for n in args.trajs:
            r = measure(env, n, list(range(args.seeds)), args.bc_steps, args.episodes, args.data_dir, args.expert_demos)
            rows = [x for x in rows if row_key(x) != row_key(r)] + [r]
            write(rows, args.out_dir)
            ae = r["action_error"]
            print(f"{env} e{n}: score {np.mean(r['score']):.3f}; action error demos {ae['demonstrations']['p50']:.3f}, "
                  f"held-out {ae['held_out_expert']['p50']:.3f}, BC 200-1000 {ae['bc_steps_200-1000'].get('p50')}; "
                  f"left {r['left_support']}, flipped {r['flipped']}", flush=True)


if __name__ == "__main__":
    main()
