"""``python -m mboil_jax.diagnose --run-dir R``: where does T_l mislead the policy?

Rolls the run's policy (one seed, deterministic) out in the true env (C MuJoCo) from N
behaviour-data states (restored exactly from their stored qpos/qvel) and measures, per
step t of the horizon:

* ``one_step_error``: ||mean T_l(s_t, a_t) - s_{t+1}||_2 on the true trajectory;
* ``open_loop_error``: ||s_hat_t - s_t||_2 where s_hat follows T_l's mean under the same
  actions (the compounding error of a model rollout);
* ``uncertainty``: the run's U(s_t, a_t) along the true trajectory;

and the discriminator's mean logit on expert states vs these rollout states.
Writes ``diagnose.json`` and ``diagnose.png`` into the run directory.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import numpy as np


@dataclasses.dataclass(frozen=True)
class DiagnoseArgs:
    run_dir: str
    seed_index: int = 0
    n: int = 256
    """start states (from the behaviour data)"""
    horizon: int | None = None
    """default: the run's horizon"""
    seed: int = 0


def diagnose(args: DiagnoseArgs) -> dict:
    import jax
    import jax.numpy as jnp

    from mboil_jax.data import load_dataset
    from mboil_jax.dynamics import Dynamics, DynamicsConfig
    from mboil_jax.envs import get_task, make_cpu
    from mboil_jax.load import _restore_raw, load_policy, run_config

    cfg = run_config(args.run_dir)
    summary_path = os.path.join(args.run_dir, "summary.json")
    if not os.path.exists(summary_path):
        raise FileNotFoundError(f"{args.run_dir}: no summary.json (diagnose a finished run)")
    with open(summary_path) as f:
        summary = json.load(f)
    env_name = cfg["env"]
    task = get_task(env_name)
    src = summary.get("behaviour_data") or summary["expert_data"]
    ds = load_dataset(src, env=env_name)
    if ds.qpos is None:
        raise ValueError(f"{src} has no qpos/qvel: true states cannot be rebuilt")
    expert = load_dataset(summary["expert_data"], env=env_name)
    horizon = args.horizon or cfg["horizon"]
    rng = np.random.default_rng(args.seed)
    idx = rng.choice(len(ds), size=args.n, replace=False)
    env = make_cpu(env_name, num_envs=args.n)
    obs = env.reset_to(ds.qpos[idx], ds.qvel[idx])
    act_fn = jax.jit(load_policy(args.run_dir, args.seed_index))
    traj_obs, traj_act = [obs], []
    for _ in range(horizon):
        a = np.asarray(act_fn(jnp.asarray(obs, jnp.float32), None))
        obs = env.step(a).obs
        traj_act.append(a)
        traj_obs.append(obs)
    env.close()
    s = np.stack(traj_obs).astype(np.float32)  # [H+1, N, d]
    acts = np.stack(traj_act).astype(np.float32)  # [H, N, a]

    d, a_dim = s.shape[-1], acts.shape[-1]
    dyn = Dynamics(d, a_dim, DynamicsConfig(penalty=cfg["penalty"]), task=task)
    models = _restore_raw(os.path.join(args.run_dir, "models"))["models"]
    from mboil_jax.dynamics import EnsembleModel, Normaliser

    pick = lambda x: jnp.asarray(x)[args.seed_index]  # noqa: E731
    norm = Normaliser(**{k: pick(v) for k, v in models["norm"].items()})
    model = EnsembleModel(params=jax.tree_util.tree_map(pick, models["params"]), norm=norm,
                          elites=pick(models["elites"]), holdout_mse=pick(models["holdout_mse"]))
    pred_fn = jax.jit(lambda o, x: dyn.predict(model, o, x))
    one_step, open_loop, unc = [], [], []
    s_hat = s[0]
    for t in range(horizon):
        p = pred_fn(jnp.asarray(s[t]), jnp.asarray(acts[t]))
        one_step.append(float(np.linalg.norm(s[t] + np.asarray(p.mean).mean(0) - s[t + 1], axis=-1).mean()))
        unc.append(float(np.asarray(dyn.uncertainty(p, cfg["penalty"])).mean()))
        ph = pred_fn(jnp.asarray(s_hat), jnp.asarray(acts[t]))
        s_hat = s_hat + np.asarray(ph.mean).mean(0)
        open_loop.append(float(np.linalg.norm(s_hat - s[t + 1], axis=-1).mean()))

    out = {"run_dir": args.run_dir, "env": env_name, "seed_index": args.seed_index, "n": args.n, "horizon": horizon,
           "one_step_error": one_step, "open_loop_error": open_loop, "uncertainty": unc, "penalty": cfg["penalty"]}
    ck = os.path.join(args.run_dir, "checkpoints")
    if os.path.isdir(ck) and cfg["algo"] != "offline_rl":
        from mboil_jax.discriminator import Discriminator

        step = max(int(x) for x in os.listdir(ck) if x.isdigit())
        disc = jax.tree_util.tree_map(pick, _restore_raw(os.path.join(ck, str(step), "default"))["states"]["disc"])
        in_size = np.asarray(disc["params"]["Dense_0"]["kernel"]).shape[0]
        if in_size == d:
            net = Discriminator(d)
            out["disc_logit_expert"] = float(np.asarray(net.logits(disc, jnp.asarray(expert.observations))).mean())
            out["disc_logit_rollout"] = float(np.asarray(net.logits(disc, jnp.asarray(s[1:].reshape(-1, d)))).mean())
    from mboil_jax.io import atomic_write_json

    atomic_write_json(os.path.join(args.run_dir, "diagnose.json"), out)
    _plot(out, os.path.join(args.run_dir, "diagnose.png"))
    return out


def _plot(out: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(1, out["horizon"] + 1)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, key, title in zip(axes, ("one_step_error", "open_loop_error", "uncertainty"),
                              ("one-step model error", "open-loop model error", f"U ({out['penalty']})")):
        ax.plot(t, out[key], marker="o")
        ax.set_title(title)
        ax.set_xlabel("step t")
    fig.suptitle(f"{out['env']}: {out['run_dir']} (seed index {out['seed_index']})")
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def main(argv=None):
    import tyro

    args = tyro.cli(DiagnoseArgs, args=argv)
    try:
        print(json.dumps(diagnose(args)))
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
