"""``python -m mboil_jax.diagnose``: where does T_l mislead the policy, and does U say so?

Both reports use true-env transitions (C MuJoCo) started from behaviour-data states
restored exactly from their stored qpos/qvel.

* **Rollout report** (``--run-dir`` only): the run's policy (one seed, deterministic) for
  the run's horizon from ``--n`` states; per step t ``one_step_error`` ||mean T_l(s_t, a_t)
  - s_{t+1}||_2, ``open_loop_error`` ||s_hat_t - s_t||_2 (s_hat follows T_l's mean under
  the same actions) and ``uncertainty`` U(s_t, a_t); the discriminator's mean logit on
  expert vs these states. ``diagnose.json``, ``diagnose.png``.
* **Discriminator report** (``--run-dir``, a state discriminator): per sample, does its reward
  sigmoid(f(s)) score held-out expert states above the states of whole true-env episodes of
  the run's policies (with and without action noise) and of random actions (AUC per group),
  and does an episode's mean reward rank it as its true return does (Spearman over all
  episodes)? ``discriminator.json``.
* **Uncertainty report** (always): per sample, does U(s, a) rank T_l's true one-step
  error? For the BC policy, the trained policy (where there is one) and uniform random
  actions, ``--check-horizon`` steps from ``--n`` behaviour states: Spearman rho(U, error)
  and U's 10th / 50th / 90th percentiles for every estimator; per output dimension the
  fraction of inputs whose log-variance is within 0.1 of a bound; U on held-out behaviour
  transitions vs the same states with uniform random actions vs held-out expert
  transitions. ``uncertainty.json``, ``uncertainty.png`` (U against the true error).

Sources: ``--run-dir R`` (the run's models and policies), or ``--env E --behaviour B
--expert-trajs N --seed S``: the model ``train`` fits for that setting and seed (loaded from
the model cache, fitted first if absent), BC trained here, or BC and the trained policy
from an exported ``--policy-file``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Any, Literal

import numpy as np

from mboil_jax.method.variants import variant
from mboil_jax.util.validation import Range

HELD_OUT_SIZE = 56_000
"""transitions of the held-out behaviour dataset (built with seed 1: the same policies and
share per policy as the training data, other episodes)"""


@dataclasses.dataclass(frozen=True)
class DiagnoseArgs:
    run_dir: str | None = None
    """a finished run: its models, BC and final policies (seed ``--seed-index``)"""
    seed_index: int = 0
    env: Literal["hopper", "halfcheetah", "walker2d"] | None = None
    """instead of --run-dir: the model that train fits for (env, behaviour, expert-trajs, seed)"""
    behaviour: Literal["w", "n", "none"] = "w"
    """with --env: the behaviour data T_l is fitted on; none: T_l fitted on the expert subset alone
    (as train's --algo alg2_expert); the report's start states then come from a ``w`` dataset of
    --heldout-size transitions (seed 0) and its held-out set from the next seed's"""
    expert_trajs: int = 3
    expert_demos: Literal["sampled", "deterministic"] = "sampled"
    """with --env: the generated expert dataset, as train's --expert-demos"""
    seed: int = 0
    """with --env: the run seed (it selects the expert subset, as in train)"""
    preset: Literal["quick", "paper"] = "paper"
    model_max_epochs: int | None = None
    model_finetune_epochs: int | None = None
    model_finetune_expert_frac: float = 0.0
    """as train's: the fine-tune's minibatch share of the expert subset (0: pooled)"""
    model_logvar_bounds: Literal["fixed", "learned"] = "fixed"
    model_logvar_min: float = -20.0
    model_lr: float | None = None
    """as train's --model-lr (default: train's)"""
    model_batch: int | None = None
    """as train's --model-batch (default: train's)"""
    penalty: str | None = None
    """the estimator called the default in the report (default: the run's, or train's)"""
    policy_file: str | None = None
    """with --env: an exported policy file (experiments/export_policies.py) holding this seed's
    BC and trained actors; without it BC is trained here and no trained policy is measured"""
    n: int = 256
    """start states (from the behaviour data)"""
    horizon: int | None = None
    """rollout report: steps (default: the run's horizon)"""
    check_horizon: int = 25
    """uncertainty report: steps of each policy's true-env rollouts"""
    heldout_size: int = HELD_OUT_SIZE
    """transitions in the held-out behaviour dataset built for the report"""
    sample_seed: int = 0
    """start-state draw and random actions"""
    disc_episodes: int = 10
    """discriminator report (--run-dir): true-env episodes per policy and action-noise level"""
    data_dir: str | None = None
    out_dir: str | None = None
    """default: the run directory, or runs/diagnose-ENV-BEHAVIOUR-eN-sS"""


DIAGNOSE_RANGES = {"seed_index": Range(lo=0, integer=True), "expert_trajs": Range(lo=1, integer=True),
                   "seed": Range(lo=0, integer=True), "model_max_epochs": Range(lo=1, integer=True),
                   "model_finetune_epochs": Range(lo=1, integer=True), "model_logvar_min": Range(hi=0.5, hi_open=True),
                   "model_finetune_expert_frac": Range(lo=0.0, hi=1.0, hi_open=True),
                   "model_lr": Range(lo=0.0, lo_open=True), "model_batch": Range(lo=1, integer=True),
                   "n": Range(lo=2, integer=True), "horizon": Range(lo=1, integer=True),
                   "check_horizon": Range(lo=1, integer=True), "heldout_size": Range(lo=100, integer=True),
                   "sample_seed": Range(lo=0, integer=True), "disc_episodes": Range(lo=3, integer=True)}


@dataclasses.dataclass
class Source:
    """What the reports measure: env, datasets, one lane's model (``dyn``, ``model``), the
    expert episodes that lane was given, its policies ``{name: act(obs)}`` and discriminator."""

    env: str
    dyn: Any
    model: Any
    behaviour: Any
    expert: Any
    subset_episodes: list
    policies: dict
    penalty: str
    horizon: int
    disc: Any = None
    disc_loss: str = "gail"
    """the run's discriminator loss (its reward is sigmoid(f) for 'gail', f for 'ipm')"""
    fit_info: dict | None = None
    """the lane model's fit record (``--env`` sources)"""


def source_from_run(args: DiagnoseArgs) -> Source:
    import jax

    from mboil_jax.data import load_dataset
    from mboil_jax.envs import get_task
    from mboil_jax.method.dynamics import Dynamics, DynamicsConfig
    from mboil_jax.run.load import lane, load_models, load_policy, run_config

    cfg = run_config(args.run_dir)
    summary_path = os.path.join(args.run_dir, "summary.json")
    if not os.path.exists(summary_path):
        raise FileNotFoundError(f"{args.run_dir}: no summary.json (diagnose a finished run)")
    with open(summary_path) as f:
        summary = json.load(f)
    env = cfg["env"]
    if not summary.get("behaviour_data"):
        raise ValueError(f"{args.run_dir}: the run has no behaviour data to start the true env from")
    behaviour = load_dataset(summary["behaviour_data"], env=env)
    expert = load_dataset(summary["expert_data"], env=env)
    if not os.path.isdir(os.path.join(args.run_dir, "models")):
        raise FileNotFoundError(f"{args.run_dir}: no models/ (a model-based run is needed)")
    model = lane(load_models(args.run_dir), args.seed_index)
    from mboil_jax.data import select_trajectories

    seed = cfg["seeds"][args.seed_index]
    subset = select_trajectories(expert, cfg["expert_trajs"], seed).meta["selected_episodes"]
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    penalty = args.penalty or cfg["penalty"]
    dyn = Dynamics(d, a, DynamicsConfig(penalty=penalty), task=get_task(env))
    policies = {"bc": jax.jit(load_policy(args.run_dir, args.seed_index, which="bc"))}
    if variant(cfg["algo"]).trains_policy:
        policies[cfg["algo"]] = jax.jit(load_policy(args.run_dir, args.seed_index))
    return Source(env, dyn, model, behaviour, expert, subset, policies, penalty, args.horizon or cfg["horizon"],
                  disc=_discriminator(args.run_dir, args.seed_index, cfg), disc_loss=cfg.get("disc_loss", "gail"))


def source_from_setting(args: DiagnoseArgs) -> Source:
    import jax

    from mboil_jax.data import select_trajectories
    from mboil_jax.envs import get_task
    from mboil_jax.method import bc
    from mboil_jax.method.dynamics import Dynamics
    from mboil_jax.run import inputs, lane_models
    from mboil_jax.run.config import TrainConfig

    expert_only = args.behaviour == "none"
    cfg = TrainConfig(env=args.env, behaviour=args.behaviour, expert_trajs=args.expert_trajs, seeds=(args.seed,),
                      **({"algo": "alg2_expert", "start_states": "expert"} if expert_only else {}),
                      expert_demos=args.expert_demos,
                      preset=args.preset, model_max_epochs=args.model_max_epochs,
                      model_finetune_epochs=args.model_finetune_epochs,
                      model_finetune_expert_frac=args.model_finetune_expert_frac, model_logvar_bounds=args.model_logvar_bounds,
                      model_logvar_min=args.model_logvar_min, penalty=args.penalty or TrainConfig.penalty, data_dir=args.data_dir, progress=False,
                      model_lr=args.model_lr or TrainConfig.model_lr,
                      model_batch=args.model_batch or TrainConfig.model_batch).resolved()
    inputs.validate(cfg)
    expert, behaviour, _, _ = inputs.load_data(cfg)
    subset = select_trajectories(expert, cfg.expert_trajs, args.seed)
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    dyn = Dynamics(d, a, lane_models.dynamics_config(cfg), task=get_task(cfg.env))
    models, fits = lane_models.fit_lane_models(cfg, dyn, behaviour, [subset], say=lambda m: print(m, file=sys.stderr))
    if expert_only:  # T_l saw no behaviour data; the report's start states and held-out set come from w
        from mboil_jax.data.generate import ensure_dataset

        behaviour, _ = ensure_dataset(cfg.env, "w", args.heldout_size, 0, cfg.data_dir, progress=False)
    if args.policy_file:
        policies = exported_policies(args.policy_file, args.seed, cfg)
    else:
        from mboil_jax.method.ppo import ActorCritic, PolicyConfig

        ac = ActorCritic(d, a, PolicyConfig(std_init=cfg.policy_std))
        params, _ = bc.train_bc_seeds(ac, [subset], [args.seed], cfg.bc_steps)
        p0 = jax.tree_util.tree_map(lambda x: x[0], params)
        policies = {"bc": jax.jit(lambda o, k=None: ac.act_deterministic(p0, o))}
    return Source(cfg.env, dyn, models[0], behaviour, expert, subset.meta["selected_episodes"], policies, cfg.penalty,
                  args.horizon or cfg.horizon, fit_info=fits[0])


def exported_policies(path: str, seed: int, cfg) -> dict:
    """``{"bc": act, <algo>: act}`` for run seed ``seed`` from an exported policy file whose run
    matches ``cfg``'s env, behaviour and expert-trajectory count."""
    import jax

    from mboil_jax.run.load import exported_policy

    with np.load(path) as z:
        seeds = z["seeds"].tolist()
        rec = json.loads(bytes(z["config_json"]).decode())
    if seed not in seeds:
        raise ValueError(f"{path}: no policy for seed {seed} (the file holds seeds {seeds})")
    rec = dict(rec, expert_demos=rec.get("expert_demos", "deterministic"))  # runs before the flag: deterministic
    for k in ("env", "behaviour", "expert_trajs", "expert_demos"):
        if rec.get(k) != getattr(cfg, k):
            raise ValueError(f"{path}: field '{k}': expected {getattr(cfg, k)!r}, the file's run used {rec.get(k)!r}")
    i = seeds.index(seed)
    return {"bc": jax.jit(exported_policy(path, i, which="bc")), rec["algo"]: jax.jit(exported_policy(path, i))}


def _discriminator(run_dir: str, seed_index: int, cfg: dict):
    from mboil_jax.run.load import lane, latest_checkpoint, restore_tree

    path = latest_checkpoint(run_dir)
    if path is None or variant(cfg["algo"]).reward != "discriminator":
        return None
    return lane(restore_tree(path)["states"]["disc"], seed_index)


def start_states(src: Source, n: int, rng: np.random.Generator):
    ds = src.behaviour
    if ds.qpos is None:
        raise ValueError(f"the {src.env} behaviour data have no qpos/qvel: true states cannot be rebuilt")
    idx = rng.choice(len(ds), size=min(n, len(ds)), replace=False)
    return ds.qpos[idx], ds.qvel[idx]


# --------------------------------------------------------------------------- rollout report
def rollout_report(src: Source, policy, n: int, sample_seed: int) -> dict:
    import jax
    import jax.numpy as jnp

    from mboil_jax.run.model_error import true_transitions

    rng = np.random.default_rng(sample_seed)
    qpos, qvel = start_states(src, n, rng)
    tr = true_transitions(src.env, policy, qpos, qvel, src.horizon, rng)
    predict = jax.jit(src.dyn.predict)
    pred_fn = lambda o, x: predict(src.model, o, x)  # noqa: E731  (the model an argument, not a constant)
    one_step, open_loop, unc = [], [], []
    # open loop: follow the start states that stay alive for the whole horizon
    full = np.flatnonzero(np.bincount(tr.start, minlength=len(qpos)) == src.horizon)
    s_hat = None
    for t in range(src.horizon):
        at = tr.step == t
        p = pred_fn(jnp.asarray(tr.obs[at]), jnp.asarray(tr.actions[at]))
        one_step.append(float(np.linalg.norm(tr.obs[at] + np.asarray(p.mean).mean(0) - tr.next_obs[at], axis=-1).mean()))
        unc.append(float(np.asarray(src.dyn.uncertainty(p, src.penalty)).mean()))
        if len(full):
            rows = np.flatnonzero(at & np.isin(tr.start, full))  # in start order, as s_hat
            s_hat = tr.obs[rows] if s_hat is None else s_hat
            ph = pred_fn(jnp.asarray(s_hat), jnp.asarray(tr.actions[rows]))
            s_hat = s_hat + np.asarray(ph.mean).mean(0)
            open_loop.append(float(np.linalg.norm(s_hat - tr.next_obs[rows], axis=-1).mean()))
    out = {"n": int(len(qpos)), "horizon": src.horizon, "one_step_error": one_step, "open_loop_error": open_loop,
           "open_loop_starts": int(len(full)), "uncertainty": unc, "penalty": src.penalty}
    net = state_discriminator(src)
    if net is not None:
        out["disc_logit_expert"] = float(np.asarray(net.logits(src.disc, jnp.asarray(src.expert.observations))).mean())
        out["disc_logit_rollout"] = float(np.asarray(net.logits(src.disc, jnp.asarray(tr.next_obs))).mean())
    return out


# --------------------------------------------------------------------------- discriminator report
DISC_NOISE = (0.0, 0.3)
"""action-noise stds (Gaussian, before clipping to [-1, 1]) under which each of the run's
policies plays the discriminator report's episodes: the noise spreads their returns"""


def state_discriminator(src: Source):
    """The run's discriminator network (its config's loss) where it scores states alone (input
    size = the observation size), else None (no discriminator, or a state-action one)."""
    from mboil_jax.method.discriminator import DiscConfig, Discriminator

    d = src.expert.observations.shape[1]
    if src.disc is None or np.asarray(src.disc["params"]["Dense_0"]["kernel"]).shape[0] != d:
        return None
    return Discriminator(d, DiscConfig(loss=src.disc_loss))


def discriminator_check(src: Source, episodes: int, sample_seed: int) -> dict | None:
    """Does the run's discriminator separate expert states from the policies' and rank whole
    episodes as the task's return does? ``disc_check.discriminator_report`` over: half of the
    expert episodes the run was not given (its reference states), the other half as a group,
    and ``episodes`` true-env episodes from common initial states of every policy of the run at
    each ``DISC_NOISE`` and of uniform random actions. None without a state discriminator."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.run.disc_check import Episodes, discriminator_report, policy_episodes

    ex = src.expert
    net = state_discriminator(src)
    if net is None:
        return None
    f = jax.jit(net.reward)

    def reward(x):
        return np.asarray(f(src.disc, jnp.asarray(x)))

    others = np.setdiff1d(np.unique(ex.episode), np.asarray(src.subset_episodes))
    if len(others) < 2:
        raise ValueError(f"discriminator report: {len(others)} expert episodes outside the run's subset (need 2)")
    others = np.random.default_rng([sample_seed, 5]).permutation(others)
    ref, held = others[: len(others) // 2], others[len(others) // 2:]
    rows = np.isin(ex.episode, held)
    _, ep = np.unique(ex.episode[rows], return_inverse=True)
    groups = {"expert (held-out episodes)": Episodes(
        ex.next_observations[rows], ep, np.bincount(ep, weights=ex.rewards[rows]), np.bincount(ep))}
    for name, pol in src.policies.items():
        for sd in DISC_NOISE:
            groups[name + (f" + noise {sd:g}" if sd else "")] = policy_episodes(
                src.env, pol, episodes, sd, np.random.default_rng([sample_seed, 6]))
    groups["random"] = policy_episodes(src.env, None, episodes, 0.0, np.random.default_rng([sample_seed, 6]))
    out = discriminator_report(reward, ex.next_observations[np.isin(ex.episode, ref)], groups, seed=sample_seed)
    out.update(reference_episodes=len(ref), disc_loss=src.disc_loss, noise=list(DISC_NOISE))
    return out


# --------------------------------------------------------------------------- uncertainty report
def heldout_behaviour(src: Source, size: int, data_dir: str | None):
    """Behaviour transitions T_l was not fitted on: for a generated dataset (ours), a fresh
    build of the same kind with the next seed (same policies, same share per policy, other
    episodes); for any other file, its own rows (then not held out: the note says so)."""
    from mboil_jax.data.generate import ensure_dataset

    meta = src.behaviour.meta
    if meta.get("kind") in ("w", "n") and meta.get("sources") and "seed" in meta:
        held, path = ensure_dataset(src.env, meta["kind"], size, int(meta["seed"]) + 1, data_dir, progress=False)
        return held, {"path": path, "kind": meta["kind"], "seed": int(meta["seed"]) + 1, "held_out": True}
    return src.behaviour, {"path": None, "held_out": False,
                           "note": "the behaviour file is not a generated dataset: its own (training) rows are used"}


def uncertainty_report(src: Source, n: int, check_horizon: int, sample_seed: int, data_dir: str | None = None,
                       heldout_size: int = HELD_OUT_SIZE) -> dict:
    """Per-sample U vs true error (``model_error``) for each policy and data set; the
    ``samples`` entry keeps the BC policy's (U, error) pairs for the plot."""
    from mboil_jax.method.dynamics import UNCERTAINTY
    from mboil_jax.run.model_error import bound_fractions, per_sample, rank_summary, true_transitions

    rng = np.random.default_rng(sample_seed)
    qpos, qvel = start_states(src, n, rng)
    out = {"env": src.env, "default_estimator": src.penalty, "estimators": list(UNCERTAINTY), "n_starts": int(len(qpos)),
           "check_horizon": check_horizon, "policies": {}, "sets": {}}
    samples = {}
    for name, pol in [*src.policies.items(), ("random", None)]:
        tr = true_transitions(src.env, pol, qpos, qvel, check_horizon, np.random.default_rng([sample_seed, 1]))
        r = per_sample(src.dyn, src.model, tr.obs, tr.actions, tr.next_obs)
        out["policies"][name] = {
            "transitions": int(len(tr.obs)), "error": _percentiles(r["error"]),
            "u": {k: rank_summary(u, r["error"]) for k, u in r["u"].items()},
            "bounds": _bounds(bound_fractions(src.dyn, src.model, tr.obs, tr.actions))}
        samples[name] = {"error": r["error"], "u": r["u"][src.penalty]}

    held, held_note = heldout_behaviour(src, heldout_size, data_dir)
    idx = np.random.default_rng([sample_seed, 2]).choice(len(held), size=min(4000, len(held)), replace=False)
    rand = true_transitions(src.env, None, held.qpos[idx], held.qvel[idx], 1, np.random.default_rng([sample_seed, 3]))
    others = np.flatnonzero(~np.isin(src.expert.episode, np.asarray(src.subset_episodes)))
    e_idx = np.random.default_rng([sample_seed, 4]).choice(others, size=min(4000, len(others)), replace=False)
    sets = {"behaviour_heldout": (held.observations[idx], held.actions[idx], held.next_observations[idx]),
            "behaviour_states_random_actions": (held.observations[idx], rand.actions, rand.next_obs),
            "expert_heldout": (src.expert.observations[e_idx], src.expert.actions[e_idx],
                               src.expert.next_observations[e_idx])}
    out["heldout_behaviour_data"] = held_note
    for name, (o, a, o2) in sets.items():
        r = per_sample(src.dyn, src.model, o, a, o2)
        out["sets"][name] = {"transitions": int(len(o)), "error": _percentiles(r["error"]),
                             "u": {k: rank_summary(u, r["error"]) for k, u in r["u"].items()}}
    out["acceptance"] = acceptance(out)
    out["samples"] = {k: {kk: vv.tolist() for kk, vv in v.items()} for k, v in samples.items()}
    return out


def _percentiles(x) -> dict:
    from mboil_jax.run.model_error import percentiles

    return {**percentiles(x), "mean": float(np.mean(x))}


def _bounds(b: dict) -> dict:
    return {"either_per_dim": b["either"].tolist(), "upper_per_dim": b["upper"].tolist(),
            "lower_per_dim": b["lower"].tolist(), "max_fraction": float(b["either"].max()),
            "dims_over_half": int((b["either"] > 0.5).sum()), "max_logvar_mean": b["max_logvar_mean"],
            "min_logvar_mean": b["min_logvar_mean"]}


ACCEPT = {"spearman": 0.5, "p90_p10": 2.0, "bound_fraction": 0.5}
"""the bars a useful U meets on the BC policy's true-env states (see ``acceptance``)"""


def acceptance(rep: dict) -> dict:
    """The default estimator on the BC policy's rollout states: rho >= 0.5, p90/p10 >= 2;
    median U on random actions above that on held-out behaviour transitions; no output
    dimension at a log-variance bound on more than half of the inputs."""
    k = rep["default_estimator"]
    bc = rep["policies"]["bc"]
    u = bc["u"][k]
    rand_med = rep["sets"]["behaviour_states_random_actions"]["u"][k]["p50"]
    held_med = rep["sets"]["behaviour_heldout"]["u"][k]["p50"]
    checks = {"spearman": u["spearman"] >= ACCEPT["spearman"], "p90_p10": u["p90_p10"] >= ACCEPT["p90_p10"],
              "random_above_behaviour": rand_med > held_med,
              "no_dim_at_bound": bc["bounds"]["max_fraction"] <= ACCEPT["bound_fraction"]}
    return {"estimator": k, "spearman": u["spearman"], "p90_p10": u["p90_p10"], "median_random_actions": rand_med,
            "median_behaviour_heldout": held_med, "max_bound_fraction": bc["bounds"]["max_fraction"],
            "checks": checks, "all": all(checks.values())}


# --------------------------------------------------------------------------- plots
def _save(fig, path: str) -> None:
    import matplotlib.pyplot as plt

    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def plot_rollout(out: dict, title: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, key, name in zip(axes, ("one_step_error", "open_loop_error", "uncertainty"),
                             ("one-step model error", "open-loop model error", f"U ({out['penalty']})")):
        ax.plot(np.arange(1, len(out[key]) + 1), out[key], marker="o")
        ax.set_title(name)
        ax.set_xlabel("step t")
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_uncertainty(reps: list[dict], path: str) -> None:
    """One panel per report: U (default estimator) against the true one-step error, per
    sample, for each policy's true-env transitions (log-log)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(reps), figsize=(4.2 * len(reps), 3.6), squeeze=False)
    for ax, rep in zip(axes[0], reps):
        for name, s in rep["samples"].items():
            rho = rep["policies"][name]["u"][rep["default_estimator"]]["spearman"]
            ax.scatter(np.maximum(s["error"], 1e-6), s["u"], s=2, alpha=0.3, label=f"{name} (rho {rho:.2f})")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("true one-step error ||mean T_l - s'||")
        ax.set_ylabel(f"U ({rep['default_estimator']})")
        ax.set_title(rep.get("title", rep["env"]), fontsize=9)
        ax.legend(fontsize=7, markerscale=4)
    fig.tight_layout()
    _save(fig, path)


FIT_KEYS = ("epochs", "stop", "holdout_mse_elites", "tag", "fit_segments")


def fit_summary(info: dict) -> dict:
    """A fit record's epochs, stop reason, holdout MSE, cache tag and ``fit_segments`` (which
    machine ran which epochs), with its shared fit's the same way where it is a fine-tune."""
    out = {k: info[k] for k in FIT_KEYS if k in info}
    if info.get("shared_fit"):
        out["shared_fit"] = {k: info["shared_fit"][k] for k in FIT_KEYS if k in info["shared_fit"]}
    return out


# --------------------------------------------------------------------------- entry
def diagnose(args: DiagnoseArgs) -> dict:
    import time

    from mboil_jax.util.io import atomic_write_json, file_sha256
    from mboil_jax.util.provenance import record

    from mboil_jax.util.validation import check

    t0 = time.time()

    check(args, DIAGNOSE_RANGES)
    if (args.run_dir is None) == (args.env is None):
        raise ValueError("give either --run-dir or --env (with --behaviour, --expert-trajs, --seed)")
    src = source_from_run(args) if args.run_dir else source_from_setting(args)
    out_dir = args.out_dir or args.run_dir or os.path.join(
        "runs", f"diagnose-{args.env}-{args.behaviour}-e{args.expert_trajs}-s{args.seed}")
    os.makedirs(out_dir, exist_ok=True)
    title = (f"{src.env}: {args.run_dir} (seed index {args.seed_index})" if args.run_dir
             else f"{src.env} {args.behaviour} e{args.expert_trajs} seed {args.seed}")
    result = {}
    if args.run_dir:
        main_policy = [p for k, p in src.policies.items() if k != "bc"]
        roll = rollout_report(src, main_policy[0] if main_policy else src.policies["bc"], args.n, args.sample_seed)
        roll.update(run_dir=args.run_dir, env=src.env, seed_index=args.seed_index,
                    provenance=record(t0, "python -m mboil_jax.diagnose"))
        atomic_write_json(os.path.join(out_dir, "diagnose.json"), roll)
        plot_rollout(roll, title, os.path.join(out_dir, "diagnose.png"))
        result["rollout"] = roll
        disc = discriminator_check(src, args.disc_episodes, args.sample_seed)
        if disc is not None:
            disc.update(run_dir=args.run_dir, env=src.env, seed_index=args.seed_index,
                        provenance=record(t0, "python -m mboil_jax.diagnose"))
            atomic_write_json(os.path.join(out_dir, "discriminator.json"), disc)
            result["discriminator"] = {k: v for k, v in disc.items() if k != "groups"}
            result["discriminator"]["auc_expert_vs_group"] = {
                k: g["auc_expert_vs_group"] for k, g in disc["groups"].items()}
    rep = uncertainty_report(src, args.n, args.check_horizon, args.sample_seed, args.data_dir, args.heldout_size)
    rep["title"] = title
    rep["source"] = {"run_dir": args.run_dir} if args.run_dir else {
        k: getattr(args, k) for k in ("env", "behaviour", "expert_trajs", "seed", "preset", "model_max_epochs",
                                      "model_finetune_epochs", "model_logvar_bounds", "model_logvar_min",
                                      "policy_file")}
    if not args.run_dir and args.policy_file:  # which policy it measured (a re-run cell exports another)
        rep["source"]["policy_sha256"] = file_sha256(args.policy_file)
    if src.fit_info:  # the refit T_l (not the cell's own): where and how long it was fitted
        rep["model_fit"] = fit_summary(src.fit_info)
    plot_uncertainty([rep], os.path.join(out_dir, "uncertainty.png"))
    rep["provenance"] = record(t0, "python -m mboil_jax.diagnose")  # wall_s: the whole diagnose so far
    atomic_write_json(os.path.join(out_dir, "uncertainty.json"), rep)
    result["uncertainty"] = {k: v for k, v in rep.items() if k != "samples"}
    result["out_dir"] = out_dir
    return result


def main(argv=None):
    import tyro

    args = tyro.cli(DiagnoseArgs, args=argv)
    from mboil_jax.errors import UserError

    try:
        out = diagnose(args)
    except (FileNotFoundError, ValueError, UserError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    acc = out["uncertainty"]["acceptance"]
    print(json.dumps({"out_dir": out["out_dir"], "acceptance": acc}))


if __name__ == "__main__":
    main()
