"""Do the weighted-BC methods weight the right samples? Per sample, on the mixed data.

For one task, ``mix`` data and one seed's expert subset, trains each method as its cell does
(``weighted_bc.WeightedBC``, the method's reference settings, ``--steps`` updates, the
trainer's key for that seed) and then evaluates the BC weight it gives every union sample
(DWBC: d / (1 - d) where d >= 0.5, else 0; ISW-BC: 1 / (1 / (D + 1e-3) - 1 + 1e-3); DemoDICE:
exp(A / (1 + alpha)) over its mean on the mix's sampled rows, one constant for every source) on three sources: the mix's expert episodes, its random
episodes, and the demonstration itself. The method does its job when the mix's expert rows
outweigh its random rows: reported as the mean / median weight per source and the AUC of
the weight for telling expert rows from random rows (1: every expert row above every random
row; 0.5: no better than chance).

    python experiments/peers_weights.py [--env hopper] [--methods dwbc iswbc demodice] [--steps 20000]

Writes experiments/results/peers_weights.{json,md} (methods merged into what is there).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS  # noqa: E402

from mboil_jax.run.disc_check import auc  # noqa: E402


def weights(wbc, nets, data, obs, act, nxt):
    """The method's BC weight ``[N]`` of union samples (obs, act, next)."""
    import jax
    import jax.numpy as jnp

    m = wbc.cfg.method
    if m == "dwbc":
        lp = wbc.logp_dims(nets.policy, obs, act)
        d = jnp.clip(jax.nn.sigmoid(wbc.logit(nets.disc, wbc.disc_in(data, obs, act, lp))), 0.1, 0.9)
        return jnp.where(d >= 0.5, d / (1 - d), 0.0)
    c = wbc.logit(nets.disc, wbc.disc_in(data, obs, act))
    r = -wbc.g_of_logit(c)
    if m == "iswbc":
        return jnp.exp(r)
    nu = lambda o: wbc.nu_net.apply(nets.nu, (o - data.obs_mean) / data.obs_std)[..., 0]  # noqa: E731
    return jnp.exp((r + wbc.cfg.gamma * nu(nxt) - nu(obs)) / (1 + wbc.cfg.alpha))  # normalised by the caller


def measure(env: str, method: str, steps: int, seed: int, n: int) -> dict:
    import jax
    import jax.numpy as jnp

    from mboil_jax.data import select_trajectories
    from mboil_jax.data.generate import DEFAULT_SIZES, ensure_dataset
    from mboil_jax.method import weighted_bc as W
    from mboil_jax.method.ppo import ActorCritic, PolicyConfig
    from mboil_jax.run.config import TrainConfig
    from mboil_jax.util.provenance import record

    t0 = time.time()
    expert, _ = ensure_dataset(env, "expert", progress=False)
    mix, mix_path = ensure_dataset(env, "mix", progress=False)
    sub = select_trajectories(expert, 1, seed)
    ac = ActorCritic(expert.observations.shape[1], expert.actions.shape[1], PolicyConfig(std_init=TrainConfig.policy_std))
    wbc = W.WeightedBC(ac, dataclasses.replace(W.METHODS[method], steps=steps))
    data = W.one_lane(W.lane_data([sub], mix))
    key = jax.random.PRNGKey(seed + 20_000)  # train_seeds' key for this seed
    k_init, k_loop = jax.random.split(key)
    state = wbc.init(k_init, data)
    state, _ = jax.jit(lambda st, ks: jax.lax.scan(lambda c, k: wbc.update(c, data, k), st, ks))(
        state, jax.random.split(k_loop, steps))
    n_exp_eps = DEFAULT_SIZES["mix"]
    from_expert = mix.episode < n_exp_eps  # the mix's first episodes are its expert ones (data.generate)
    rng = np.random.default_rng(0)
    out = {}
    for name, rows, src in (("mix_expert", np.flatnonzero(from_expert), mix), ("mix_random", np.flatnonzero(~from_expert), mix),
                            ("demonstration", np.arange(len(sub)), sub)):
        idx = rng.choice(rows, size=min(n, len(rows)), replace=False)
        w = np.asarray(weights(wbc, state.nets, data, jnp.asarray(src.observations[idx]), jnp.asarray(src.actions[idx]),
                               jnp.asarray(src.next_observations[idx])), np.float64)
        out[name] = w
    if method == "demodice":  # one constant for every source: the mean over the mix's rows (the union's bulk)
        scale = np.concatenate([out["mix_expert"], out["mix_random"]]).mean()
        out = {k: v / scale for k, v in out.items()}
    summary = {k: {"mean": float(v.mean()), "median": float(np.median(v)), "zero_fraction": float(np.mean(v == 0)),
                   "rows": int(len(v))} for k, v in out.items()}
    return {"env": env, "method": method, "seed": seed, "steps": steps, "weights": summary,
            "auc_mix_expert_vs_random": auc(out["mix_expert"], out["mix_random"]),
            "mix_data": mix_path, "mix_sha256": mix.checksum(), "expert_sha256": expert.checksum(),
            **record(t0, "python experiments/peers_weights.py")}


def write(rows: list[dict]) -> None:
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    rows = sorted(rows, key=lambda r: (r["env"], r["method"]))
    atomic_write_json(os.path.join(RESULTS, "peers_weights.json"), rows)
    md = ["# peers_weights", "",
          "Per sample: the BC weight each method gives the mixed data's expert rows, its random rows and "
          "the demonstration (1 trajectory), after training as its cell does. AUC: P(weight of an expert row > "
          "weight of a random row).", "",
          "| env | method | steps | mix expert: mean / median | mix random: mean / median | demonstration: mean / median | AUC expert vs random |",
          "|---|---|---|---|---|---|---|"]
    for r in rows:
        w = r["weights"]
        md.append(f"| {r['env']} | {r['method']} | {r['steps']} | " + " | ".join(
            f"{w[k]['mean']:.3g} / {w[k]['median']:.3g}" for k in ("mix_expert", "mix_random", "demonstration"))
            + f" | {r['auc_mix_expert_vs_random']:.3f} |")
    md += ["", "Runs:", ""] + [f"* {r['env']} {r['method']}: seed {r['seed']}, {r['device']}, commit "
                               f"{str(r['commit'])[:12]}, {r['wall_s']} s, mix data {r['mix_sha256'][:8]}, `{r['command']}`"
                               for r in rows]
    atomic_write_text(os.path.join(RESULTS, "peers_weights.md"), "\n".join(md) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="hopper")
    ap.add_argument("--methods", nargs="*", default=["dwbc", "iswbc", "demodice"])
    ap.add_argument("--steps", type=int, default=20000, help="the trainer's --bc-steps default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows", type=int, default=5000, help="rows evaluated per source")
    args = ap.parse_args()
    path = os.path.join(RESULTS, "peers_weights.json")
    rows = json.load(open(path)) if os.path.exists(path) else []
    for m in args.methods:
        r = measure(args.env, m, args.steps, args.seed, args.rows)
        rows = [x for x in rows if (x["env"], x["method"]) != (r["env"], r["method"])] + [r]
        write(rows)
        print(m, {k: round(v["mean"], 3) for k, v in r["weights"].items()}, "AUC", round(r["auc_mix_expert_vs_random"], 3),
              f"({r['wall_s']} s)", flush=True)


if __name__ == "__main__":
    main()
