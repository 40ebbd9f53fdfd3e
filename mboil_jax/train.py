"""``python -m mboil_jax.train``: fit T_l, train Algorithm 2 (and BC beside it), evaluate.

Host loop per chunk of epochs: one ``jit(vmap over seeds)(scan over epochs)`` call,
then true-env evaluation of every seed, CSV/TensorBoard logs and an orbax checkpoint.
The run directory holds ``config.json``, ``metrics.csv``, ``evals.json``, TensorBoard
events, ``checkpoints/`` and, at the end, ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")

import numpy as np  # noqa: E402

from mboil_jax.config import TrainConfig  # noqa: E402
from mboil_jax.io import atomic_write_json  # noqa: E402
from mboil_jax.variants import POLICY_TRAINING, variant  # noqa: E402


from mboil_jax.errors import RunFault, UserError  # noqa: E402  (re-exported: train.UserError)


# --------------------------------------------------------------------------- inputs
def validate(cfg: TrainConfig) -> None:
    """Every flag checked (``config.TRAIN_RANGES`` and the rules below) before anything runs."""
    from mboil_jax.config import TRAIN_RANGES
    from mboil_jax.validation import check

    try:
        check(cfg, TRAIN_RANGES)
    except ValueError as e:
        raise UserError(str(e)) from None
    if not cfg.seeds:
        raise UserError("--seeds needs at least one seed")
    if len(set(cfg.seeds)) != len(cfg.seeds):
        raise UserError(f"--seeds must be distinct, got {list(cfg.seeds)}")
    if cfg.resume and cfg.overwrite:
        raise UserError("--resume and --overwrite exclude each other")
    for p in (cfg.expert_data, cfg.behaviour_data):
        if p is not None and not os.path.exists(p):
            raise UserError(f"dataset file not found: {p}")


def prepare_run_dir(cfg: TrainConfig) -> str:
    from mboil_jax import rundir

    run_dir = cfg.run_dir or cfg.default_run_dir
    rundir.prepare(run_dir, "config.json", cfg.identity(), cfg.resume, cfg.overwrite)
    return run_dir


def load_data(cfg: TrainConfig):
    """Expert dataset, behaviour dataset (or None), and their file paths."""
    from mboil_jax.data import DatasetError, load_dataset
    from mboil_jax.data.generate import ensure_dataset

    try:
        if cfg.expert_data:
            expert, expert_path = load_dataset(cfg.expert_data, env=cfg.env), cfg.expert_data
        else:
            expert, expert_path = ensure_dataset(cfg.env, "expert", None, 0, cfg.data_dir, progress=cfg.progress)
        behaviour, behaviour_path = None, None
        v = variant(cfg.algo)
        if v.behaviour == "required" and cfg.behaviour == "none":
            raise UserError(f"--algo {cfg.algo} needs behaviour data (its reward labels): pass --behaviour w or n")
        if cfg.behaviour != "none" and v.behaviour != "unused":
            if cfg.behaviour_data:
                behaviour, behaviour_path = load_dataset(cfg.behaviour_data, env=cfg.env), cfg.behaviour_data
            else:
                behaviour, behaviour_path = ensure_dataset(cfg.env, cfg.behaviour, cfg.behaviour_size, 0, cfg.data_dir,
                                                           progress=cfg.progress)
    except DatasetError as e:
        raise UserError(str(e)) from None
    except FileNotFoundError as e:
        raise UserError(str(e)) from None
    if cfg.expert_trajs > expert.num_episodes:
        raise UserError(f"--expert-trajs {cfg.expert_trajs} is more than the {expert.num_episodes} trajectories in "
                        f"the expert dataset {expert_path}")
    return expert, behaviour, expert_path, behaviour_path


# --------------------------------------------------------------------------- model
def fit_or_load_model(dyn, data_ds, key_seed: int, cache_dir: str, progress: bool, log=print, init=None,
                      init_tag: str = "", max_epochs: int | None = None):
    """``model_cache.fit_or_load`` with a fit's ``ValueError`` as a ``UserError``."""
    from mboil_jax import model_cache

    try:
        return model_cache.fit_or_load(dyn, data_ds, key_seed, cache_dir, progress, log, init, init_tag, max_epochs)
    except ValueError as e:
        raise UserError(f"dynamics fit: {e}") from None


# --------------------------------------------------------------------------- main run
def device_name() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def run(cfg: TrainConfig) -> dict:
    """One run (a cell: one algorithm, data setting and expert-trajectory count, its seeds
    vmapped). Returns its summary."""
    return run_batch([cfg])[0]


# identity fields that may differ between the cells of one batch
BATCH_FREE = ("expert_trajs", "seeds")


def run_batch(cfgs: list[TrainConfig], batch_dir: str | None = None) -> list[dict]:
    """Runs several cells that differ only in ``expert_trajs`` and ``seeds`` as one
    computation: every (cell, seed) pair is a *lane* of the same vmapped training step
    (expert data zero-padded per lane), so the cells share one compile, one training loop
    and one evaluation per chunk. Lane (cell, seed s) computes exactly what the cell run
    alone computes for seed s (same keys, same data). Each cell's run directory gets its
    ``config.json``, ``summary.json``, ``bc_policy``, ``final_policy`` and ``models``;
    checkpoints, logs and evaluations of the batch live in ``batch_dir``."""
    cfgs = [c.resolved() for c in cfgs]
    for c in cfgs:
        validate(c)
    base = cfgs[0]
    multi = len(cfgs) > 1
    if multi:
        ref_id = {k: v for k, v in base.identity().items() if k not in BATCH_FREE}
        for c in cfgs[1:]:
            other = {k: v for k, v in c.identity().items() if k not in BATCH_FREE}
            if other != ref_id:
                diff = sorted(k for k in ref_id if ref_id[k] != other.get(k))
                raise UserError(f"the cells of a batch may differ only in {list(BATCH_FREE)}; these differ in {diff}")
        dirs = [c.run_dir or c.default_run_dir for c in cfgs]
        if len(set(dirs)) != len(dirs):
            raise UserError(f"every cell of a batch needs its own run directory, got {dirs}")
        if batch_dir is None:
            raise UserError("a batch of several cells needs a batch directory (--batch-dir)")
        if batch_dir in dirs:
            raise UserError(f"the batch directory {batch_dir} must not be one of the cells' run directories")
    from mboil_jax import rundir

    with rundir.RunDirLock([c.run_dir or c.default_run_dir for c in cfgs] + ([batch_dir] if multi else [])):
        return _run_locked(cfgs, batch_dir, multi)


def _run_locked(cfgs: list[TrainConfig], batch_dir: str | None, multi: bool) -> list[dict]:
    """``run_batch`` once every directory it writes is locked to this process."""
    from mboil_jax import rundir

    base = cfgs[0]
    run_dirs = [prepare_run_dir(c) for c in cfgs]
    work_dir = run_dirs[0]
    if multi:
        rundir.prepare(batch_dir, "batch.json", [c.identity() for c in cfgs], base.resume, base.overwrite)
        work_dir = batch_dir
    t_start = time.time()
    expert, behaviour, expert_path, behaviour_path = load_data(max(cfgs, key=lambda c: c.expert_trajs))

    import jax
    import jax.numpy as jnp

    from mboil_jax.checkpoint import load_tree, save_tree
    from mboil_jax.data import select_trajectories
    from mboil_jax.envs import get_task
    from mboil_jax.evaluate import evaluate_seeds, normalise, reference_returns
    from mboil_jax.ppo import ActorCritic, PolicyConfig

    try:
        ref = reference_returns(base.env)
    except FileNotFoundError as e:
        raise UserError(str(e)) from None
    for c, rd in zip(cfgs, run_dirs):
        os.makedirs(rd, exist_ok=True)
        atomic_write_json(os.path.join(rd, "config.json"), c.identity())
    if multi:
        os.makedirs(work_dir, exist_ok=True)
        atomic_write_json(os.path.join(work_dir, "batch.json"), [c.identity() for c in cfgs])
    task = get_task(base.env)
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    lanes = [(i, s) for i, c in enumerate(cfgs) for s in c.seeds]  # (cell index, seed)
    seeds = [s for _, s in lanes]
    S = len(lanes)
    labels = seeds if not multi else [f"e{cfgs[i].expert_trajs}s{s}" for i, s in lanes]
    subsets = [select_trajectories(expert, cfgs[i].expert_trajs, s) for i, s in lanes]
    cfg = dataclasses.replace(base, seeds=tuple(seeds))  # the batch's lanes (seeds may repeat across cells)
    ac = ActorCritic(d, a, PolicyConfig(std_init=cfg.policy_std))
    act_fn = jax.jit(jax.vmap(ac.act_deterministic))
    log_lines: list[str] = []

    def say(msg):
        log_lines.append(msg)
        print(msg, flush=True)

    cells_txt = ", ".join(f"{c.expert_trajs} expert trajectories (seeds {list(c.seeds)})" for c in cfgs)
    say(f"[mboil_jax] {cfg.algo} on {cfg.env}: {cells_txt}, behaviour {cfg.behaviour}"
        f"{'' if behaviour is None else f' ({len(behaviour)} transitions)'}, device {device_name()}"
        + (f"; {len(cfgs)} cells batched as {S} lanes" if multi else ""))

    # ---------------------------------------------------------------- BC
    results: dict = {}
    bc_path = os.path.join(work_dir, "bc.json")
    bc_dir = os.path.join(work_dir, "bc_policy")
    v = variant(cfg.algo)
    warm = v.trains_policy and cfg.policy_init == "bc"
    bc_params = None
    if not v.trains_policy or cfg.compare_bc or warm:
        if os.path.exists(bc_path) and os.path.exists(bc_dir):
            with open(bc_path) as f:
                results["bc"] = json.load(f)
            like = jax.vmap(ac.init)(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))
            bc_params = load_tree(bc_dir, {"policy": like})["policy"]
        else:
            t = time.time()
            bc_params, bc_m = train_bc_seeds(ac, subsets, seeds, cfg.bc_steps)
            rets = evaluate_seeds(cfg.env, act_fn, bc_params, S, cfg.final_eval_episodes, seed=123)
            scores = normalise(rets.mean(1), ref)
            results["bc"] = {"scores": scores.tolist(), "returns": rets.mean(1).tolist(),
                             "final_train_loss": np.asarray(bc_m["train_loss"][:, -1]).tolist(),
                             "steps": cfg.bc_steps, "wall_s": round(time.time() - t, 1)}
            if os.path.exists(bc_dir):
                shutil.rmtree(bc_dir)
            save_tree(bc_dir, {"policy": bc_params})
            atomic_write_json(bc_path, results["bc"])  # last: bc.json marks the BC result complete
        say(f"bc: normalised score {np.mean(results['bc']['scores']):.3f} +- {np.std(results['bc']['scores']):.3f}")

    final_policy = bc_params
    if v.trains_policy:
        results[cfg.algo], final_policy = run_model_based(cfg, work_dir, expert, behaviour, subsets, ac, act_fn, ref,
                                                          task, say, init_policy=bc_params if warm else None,
                                                          labels=labels)
    if v.trains_policy and not cfg.compare_bc:
        results.pop("bc", None)

    wall = time.time() - t_start
    batch_models = None  # the batch's fitted models (all lanes), split per cell below
    if multi and os.path.exists(os.path.join(work_dir, "models")):
        from mboil_jax.load import restore_tree

        batch_models = restore_tree(os.path.join(work_dir, "models"))["models"]
    summaries = []
    for ci, (c, rd) in enumerate(zip(cfgs, run_dirs)):
        idx = [j for j, (i, _) in enumerate(lanes) if i == ci]
        res = {k: _lanes(v, idx, S) for k, v in results.items()}
        main_scores = res[c.algo]["scores"]
        summary = {
            "algo": c.algo, "env": c.env, "behaviour": "none" if behaviour is None else c.behaviour,
            "expert_trajs": c.expert_trajs,
            "seeds": list(c.seeds), "scores": main_scores, "mean": float(np.mean(main_scores)),
            "std": float(np.std(main_scores)),
            "start_states": c.start_states, "horizon": c.horizon, "penalty": c.penalty,
            "penalty_coef": c.penalty_coef, "penalty_scale": c.penalty_scale, "epochs": c.epochs,
            "rollouts": c.rollouts,
            "wall_s": round(wall, 1), "device": device_name(),
            "reference_returns": {"random": ref[0], "expert": ref[1]},
            "expert_data": expert_path, "expert_sha256": expert.checksum(),
            "behaviour_data": behaviour_path, "behaviour_sha256": None if behaviour is None else behaviour.checksum(),
            "command": " ".join(sys.argv), "commit": _commit(),
            "results": res,
        }
        if multi:
            summary["batch"] = {"dir": batch_dir, "cells": run_dirs, "lanes": S,
                                "note": "wall_s is the whole batch's (all its cells ran as lanes of one computation)"}
            take = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(x)[jnp.asarray(idx)], tree)  # noqa: E731
            for name, key, tree in (("bc_policy", "policy", bc_params),
                                    ("final_policy", "policy", final_policy if v.trains_policy else None),
                                    ("models", "models", batch_models)):
                if tree is not None:
                    if os.path.exists(os.path.join(rd, name)):
                        shutil.rmtree(os.path.join(rd, name))
                    save_tree(os.path.join(rd, name), {key: take(tree)})
        atomic_write_json(os.path.join(rd, "summary.json"), summary)
        print_table(summary)
        summaries.append(summary)
    return summaries


PER_LANE_KEYS = ("scores", "returns", "final_train_loss", "model_fits", "uncertainty_mean")


def _lanes(res, idx: list[int], S: int):
    """A result dict restricted to lanes ``idx``: the per-lane lists (``PER_LANE_KEYS``,
    also inside each entry of ``evals``) are sliced; everything else is kept."""
    out = {}
    for k, v in res.items():
        if k in PER_LANE_KEYS and isinstance(v, list) and v:  # (advil fits no model: [])
            assert len(v) == S, (k, len(v), S)
            out[k] = [v[j] for j in idx]
        elif k == "evals":
            out[k] = [_lanes(e, idx, S) for e in v]
        else:
            out[k] = v
    return out



def dynamics_config(cfg):
    """The ``DynamicsConfig`` a run's ``TrainConfig`` fits T_l with (a run recorded before
    ``model_min_steps_per_epoch`` existed reads as 0, what it ran with)."""
    from mboil_jax.dynamics import DynamicsConfig

    return DynamicsConfig(penalty=cfg.penalty, max_epochs=cfg.model_max_epochs, steps_per_epoch=cfg.model_steps_per_epoch,
                          min_steps_per_epoch=cfg.model_min_steps_per_epoch or 0, step_mode=cfg.model_step,
                          logvar_bounds=cfg.model_logvar_bounds, logvar_min=cfg.model_logvar_min)


FLAT_U = 1.2
"""U's p90 / p10 on a model's training data below which the trainer warns that the penalty
is (nearly) a constant"""


def fit_lane_models(cfg, dyn, behaviour, subsets, say=print):
    """T_l for each lane's expert subset (fitted, or loaded from the model cache): one list
    of ``EnsembleModel`` and one of fit records (epochs, stop reason, holdout MSE, U_ref).
    With behaviour data and ``--model-fit finetune``, one shared fit on the behaviour data,
    then a fine-tune per distinct subset on behaviour + subset."""
    from mboil_jax.data.generate import default_data_dir
    from mboil_jax.data.schema import concat

    cache = os.path.join(cfg.data_dir or default_data_dir(), "models")
    models, fit_infos, seen = [], [], {}
    base = None
    if subsets and behaviour is not None and cfg.model_fit == "finetune":
        # one fit on the behaviour data (shared by every run on it), then per expert subset a
        # short fine-tune on behaviour + that subset: no model sees trajectories its run lacks
        base = fit_or_load_model(dyn, behaviour, 0, cache, cfg.progress, log=say)
        say(f"dynamics: shared fit on the behaviour data: {base[1]['epochs']} epochs, holdout MSE "
            f"{base[1]['holdout_mse_elites']:.4f}; fine-tuning per expert subset ({cfg.model_finetune_epochs} epochs)")
    if base is not None and cfg.model_finetune_lanes:
        from mboil_jax import model_cache

        distinct = list({tuple(sub.meta["selected_episodes"]): sub for sub in subsets}.items())
        try:
            fitted = model_cache.finetune_or_load_lanes(dyn, behaviour, [sub for _, sub in distinct], 0, cache, base[0],
                                                        base[1]["tag"], cfg.model_finetune_epochs, cfg.progress, say)
        except ValueError as e:
            raise UserError(f"dynamics fit: {e}") from None
        seen.update({key: hit for (key, _), hit in zip(distinct, fitted)})
    for sub in subsets:
        key = tuple(sub.meta["selected_episodes"])
        fit_ds = None  # behaviour + subset, concatenated only where a fit or U_ref needs it
        if key not in seen or "penalty_ref" not in seen[key][1]:
            fit_ds = sub if behaviour is None else concat([behaviour, sub])
        if key not in seen:
            if base is None:
                seen[key] = fit_or_load_model(dyn, fit_ds, 0, cache, cfg.progress, log=say)
            else:
                seen[key] = fit_or_load_model(dyn, fit_ds, 0, cache, cfg.progress, log=say, init=base[0],
                                              init_tag=base[1]["tag"], max_epochs=cfg.model_finetune_epochs)
        m, info = seen[key]
        if "penalty_ref" not in info:
            ref = dyn.reference_uncertainty(m, fit_ds.observations, fit_ds.actions)
            info = dict(info, penalty_ref=ref["mean"], penalty_ref_p90_p10=ref["p90"] / ref["p10"])
            seen[key] = (m, info)
            if ref["p90"] / ref["p10"] < FLAT_U:
                say(f"warning: U ({cfg.penalty}) is nearly constant on the model's own training data (p10 "
                    f"{ref['p10']:.5g}, p90 {ref['p90']:.5g}): the penalty will not tell states apart; "
                    "`python -m mboil_jax.diagnose` measures whether U tracks the model's error")
        models.append(m)
        rec = {k: info[k] for k in ("epochs", "stop", "holdout_mse_elites", "grad_steps", "lanes", "penalty_ref",
                                    "penalty_ref_p90_p10") if k in info}
        rec["fit_wall_s"] = info.get("fit_wall_s")
        if base is not None:
            rec["shared_fit"] = {k: base[1].get(k) for k in ("tag", "epochs", "stop", "holdout_mse_elites",
                                                              "grad_steps", "fit_wall_s")}
        fit_infos.append(rec)
    return models, fit_infos


def prepare_model_based(cfg, expert, behaviour, subsets, ac, task, say, run_dir=None):
    """Fits (or loads) T_l per expert subset and builds the algorithm and its per-seed
    ``EpochData``: returns (algo, data, fit_infos). Shared by the trainer and sweeps."""
    import jax
    import jax.numpy as jnp

    from mboil_jax import envs
    from mboil_jax.algorithms import Algorithm2, EpochConfig, EpochData
    from mboil_jax.discriminator import DiscConfig
    from mboil_jax.dynamics import Dynamics
    from mboil_jax.ppo import PPOConfig

    S = len(cfg.seeds)
    v = variant(cfg.algo)
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    dyn = Dynamics(d, a, dynamics_config(cfg), task=task)
    models, fit_infos = fit_lane_models(cfg, dyn, behaviour, subsets if v.fits_model else [], say)
    if models and run_dir is not None:
        from mboil_jax.checkpoint import save_tree

        model_dir = os.path.join(run_dir, "models")
        if os.path.exists(model_dir):
            shutil.rmtree(model_dir)
        save_tree(model_dir, {"models": jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)})
    if fit_infos:
        say(f"dynamics: holdout MSE (elites, normalised) {[round(f['holdout_mse_elites'], 4) for f in fit_infos]}")
        if cfg.penalty_scale == "data":
            say(f"penalty: U_ref (mean {cfg.penalty} U on each model's training data, state units) "
                f"{[round(f['penalty_ref'], 4) for f in fit_infos]}; reward = score - {cfg.penalty_coef} * U / U_ref")
    start_mode = cfg.start_states
    if behaviour is None and start_mode == "behaviour":
        say("start states: no behaviour data, 'behaviour' falls back to 'expert'")
        start_mode = "expert"
    stack = lambda xs: jnp.stack([jnp.asarray(x) for x in xs])  # noqa: E731

    def rows(ds):
        """Start-state rows: observations (model rollouts) or qpos|qvel (true-env rollouts)."""
        if v.rollouts == "model":
            return ds.observations
        if ds.qpos is None or ds.qvel is None:
            raise UserError(f"--algo {cfg.algo} starts the true env from dataset states and needs 'qpos'/'qvel' in the "
                            "datasets; these have none (e.g. Minari imports)")
        return np.concatenate([ds.qpos, ds.qvel], -1).astype(np.float32)

    def initial_states(ds):
        first = np.r_[True, ds.episode[1:] != ds.episode[:-1]]
        return rows(ds)[first]

    if start_mode == "initial":
        shared = initial_states(behaviour) if behaviour is not None else initial_states(subsets[0])[:1]
        own = [initial_states(s) for s in subsets]
    else:
        shared = rows(behaviour) if behaviour is not None else rows(subsets[0])[:1]
        own = [rows(s) for s in subsets]
    all_obs = [np.concatenate([shared, rows(s)]) for s in subsets]
    expert_obs, expert_count = pad_stack([s.observations for s in subsets])
    start_seed, start_seed_count = pad_stack(own)
    data = EpochData(
        model=jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models) if models else None,
        expert_obs=expert_obs,
        expert_act=pad_stack([s.actions for s in subsets])[0],
        expert_next_obs=pad_stack([s.next_observations for s in subsets])[0],
        expert_count=expert_count,
        start_seed=start_seed, start_seed_count=start_seed_count, start_shared=jnp.asarray(shared),
        box_lo=stack([o.min(0) for o in all_obs]), box_hi=stack([o.max(0) for o in all_obs]),
        penalty_coef=jnp.asarray([cfg.penalty_coef / (f["penalty_ref"] if cfg.penalty_scale == "data" else 1.0)
                                  if v.penalised else 0.0 for f in (fit_infos or [{}] * S)], jnp.float32),
        bc_coef=jnp.full((S,), cfg.bc_coef if v.bc_term else 0.0, jnp.float32),
    )
    epoch_cfg = EpochConfig(horizon=cfg.horizon, rollouts=cfg.rollouts,
                            start_states=start_mode if start_mode != "behaviour" or behaviour is not None else "expert")
    reward_model = None
    if v.reward == "reward_model":
        from mboil_jax.reward_model import RewardModel

        reward_model = RewardModel(d, a)
        rp, rmse = reward_model.fit(behaviour.observations, behaviour.actions, behaviour.next_observations,
                                    behaviour.rewards, jax.random.PRNGKey(7))
        say(f"reward model: train MSE {rmse:.4f} (reward units)")
        data = data.replace(reward_params=jax.tree_util.tree_map(lambda x: jnp.stack([x] * S), rp))
    epoch_cfg = dataclasses.replace(epoch_cfg, disc_input=v.disc_input, use_disc=v.reward == "discriminator")
    algo = Algorithm2(d, a, dyn, ac, epoch_cfg, PPOConfig(),
                      DiscConfig(loss=cfg.disc_loss, clip=cfg.disc_clip), reward_model=reward_model,
                      true_env=envs.make(cfg.env) if v.rollouts == "true_env" else None)
    return algo, data, fit_infos


def run_model_based(cfg, run_dir, expert, behaviour, subsets, ac, act_fn, ref, task, say, init_policy=None,
                    labels=None):
    """Algorithm 2 and its model-based variants: one code path, chosen by ``cfg.algo``.
    ``cfg.seeds`` holds one seed per lane (``subsets``); ``labels`` name the lanes in the
    logs (default: the seeds). ``init_policy``: stacked per-lane policy parameters to
    start from (``--policy-init bc``). Returns (result dict, final stacked policy)."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.algorithms import PER_SEED_AXES, epoch_keys, make_chunk_fn
    from mboil_jax.checkpoint import Checkpointer
    from mboil_jax.evaluate import evaluate_seeds, normalise
    from mboil_jax.logs import RunLogger
    from mboil_jax.sharding import seed_mesh, shard_epoch_data, shard_seeds

    seeds = list(cfg.seeds)
    S = len(seeds)
    algo, data, fit_infos = prepare_model_based(cfg, expert, behaviour, subsets, ac, task, say, run_dir)
    seed_keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))
    mesh = seed_mesh(S)
    states = jax.vmap(algo.init)(seed_keys)
    if init_policy is not None:
        states = states.replace(policy=init_policy, policy_opt=jax.vmap(algo.policy_opt.init)(init_policy))
    states = shard_seeds(states, mesh)
    data = shard_epoch_data(data, mesh, PER_SEED_AXES)
    if mesh.size > 1:
        say(f"seeds sharded over {mesh.size} devices")
    run_chunk = make_chunk_fn(algo)
    ckpt = Checkpointer(run_dir)
    evals_path = os.path.join(run_dir, "evals.json")
    evals: list[dict] = []
    last_u = None
    epoch = 0
    if cfg.resume and ckpt.latest_step() is not None:
        restored = restore_newest_readable(ckpt, {"states": states, "epoch": jnp.zeros((), jnp.int32)}, say)
        states, epoch = shard_seeds(restored["states"], mesh), int(restored["epoch"])
        if os.path.exists(evals_path):
            with open(evals_path) as f:
                evals = [e for e in json.load(f) if e["epoch"] <= epoch]
        say(f"resumed from {ckpt.dir} at epoch {epoch}")
    logger = RunLogger(run_dir, labels or seeds, resume_epoch=epoch)
    from tqdm import tqdm

    bar = tqdm(total=cfg.epochs, initial=epoch, desc=f"{cfg.algo} {cfg.env}", disable=not cfg.progress, file=sys.stdout)
    t_loop = time.time()
    # Ctrl-C stops after the chunk in progress, once its checkpoint is written (a second
    # Ctrl-C interrupts at once): an interrupt never lands inside a checkpoint save.
    stop = {"requested": False}

    def on_sigint(signum, frame):
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        print("\ninterrupt: stopping after this chunk (Ctrl-C again to stop now)", flush=True)

    import signal

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        while epoch < cfg.epochs:
            n = min(cfg.chunk_epochs, cfg.epochs - epoch)
            new_states, metrics = run_chunk(states, data, shard_seeds(epoch_keys(seed_keys, epoch, n), mesh))
            metrics = jax.tree_util.tree_map(np.asarray, metrics)
            bad = [k for k, v in metrics.items() if not np.all(np.isfinite(v))]
            bad_params = [name for name, tree in (("policy parameters", new_states.policy),
                                                  ("discriminator parameters", new_states.disc))
                          if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(tree))]
            if bad or bad_params:
                e_bad = epoch + int(np.argmax(~np.isfinite(metrics[bad[0]]).any(0))) if bad else epoch + n - 1
                raise FloatingPointError(f"non-finite {bad + bad_params} at epoch {e_bad}; "
                                         f"the last good checkpoint (epoch {ckpt.latest_step()}) is kept")
            states = new_states
            epoch += n
            last_u = metrics["uncertainty_mean"].mean(1)  # per seed, mean over the chunk's epochs
            rets = evaluate_seeds(cfg.env, act_fn, states.policy, S, cfg.eval_episodes, seed=epoch)
            scores = normalise(rets.mean(1), ref)
            evals.append({"epoch": epoch, "scores": scores.tolist(), "returns": rets.mean(1).tolist()})
            logger.log_chunk(epoch - n, metrics, scores)
            try:
                ckpt.save(epoch, {"states": states, "epoch": jnp.asarray(epoch, jnp.int32)})
            except OSError as e:
                raise RunFault(f"the checkpoint at epoch {epoch} could not be written to {ckpt.dir} ({e}); the "
                               f"checkpoint at epoch {ckpt.latest_step()} is kept: fix the cause (e.g. free disk "
                               "space) and continue with --resume") from None
            atomic_write_json(evals_path, evals)
            bar.update(n)
            if not cfg.progress:  # one line per chunk instead of the bar
                print(f"{cfg.algo} {cfg.env}: epoch {epoch}/{cfg.epochs}, score {scores.mean():.3f} +- {scores.std():.3f}"
                      f", U {metrics['uncertainty_mean'][:, -1].mean():.3f}, {time.time() - t_loop:.0f} s", flush=True)
            bar.set_postfix(score=f"{scores.mean():.3f}+-{scores.std():.3f}", U=f"{metrics['uncertainty_mean'][:, -1].mean():.3f}")
            if stop["requested"] and epoch < cfg.epochs:
                raise KeyboardInterrupt
    except RunFault:
        bar.close()
        logger.close()
        signal.signal(signal.SIGINT, previous)
        raise
    except KeyboardInterrupt:
        bar.close()
        logger.close()
        say(f"interrupted: the checkpoint at epoch {ckpt.latest_step()} is kept; continue with --resume")
        ckpt.close()
        signal.signal(signal.SIGINT, previous)
        raise SystemExit(130)
    signal.signal(signal.SIGINT, previous)
    bar.close()
    logger.close()
    ckpt.close()
    loop_wall = time.time() - t_loop
    rets = evaluate_seeds(cfg.env, act_fn, states.policy, S, cfg.final_eval_episodes, seed=99_991)
    scores = normalise(rets.mean(1), ref)
    signal = penalty_signal(last_u, fit_infos) if variant(cfg.algo).penalised else None
    if signal and not signal["tracks_state"]:
        say(f"warning: {signal['note']}")
    return {"scores": scores.tolist(), "returns": rets.mean(1).tolist(), "eval_episodes": cfg.final_eval_episodes,
            "model_fits": fit_infos, "train_loop_wall_s": round(loop_wall, 1), "evals": evals[-5:],
            "uncertainty_mean": None if last_u is None else last_u.tolist(), "penalty_signal": signal}, states.policy


def penalty_signal(last_u, fit_infos) -> dict | None:
    """Does the penalty carry information? Per lane, the mean U along the last chunk's rollouts
    over U_ref (U's mean on the model's own training data): a ratio within 1% of 1 in every
    lane, with U nearly constant on the training data, means U did not tell the policy's
    states from the data's."""
    if last_u is None or not fit_infos or any("penalty_ref" not in f for f in fit_infos):
        return None
    ratio = [float(u) / f["penalty_ref"] for u, f in zip(last_u, fit_infos)]
    spread = [f.get("penalty_ref_p90_p10") for f in fit_infos]
    tracks = any(abs(r - 1.0) > 0.01 for r in ratio)
    note = ("U along the rollouts differs from U_ref by more than 1% in at least one lane" if tracks else
            "U along the training rollouts equals U_ref within 1% in every lane"
            + (f" and is nearly constant on the training data (p90/p10 {min(x for x in spread if x):.4f})"
               if all(spread) and min(spread) < FLAT_U else
               ": the policy stays where the model's uncertainty is as on its training data"))
    return {"u_over_ref": ratio, "ref_p90_p10": spread, "tracks_state": tracks, "note": note}


def restore_newest_readable(ckpt, like, say):
    """The newest checkpoint that restores; an unreadable one (truncated or corrupted files)
    is skipped with a warning naming it. ``RunFault`` if none restores."""
    steps = ckpt.all_steps()
    for step in steps:
        try:
            return ckpt.restore(like, step=step)
        except Exception as e:  # orbax / tensorstore raise several types for damaged files
            where = ckpt.set_aside(step)
            say(f"warning: the checkpoint at epoch {step} cannot be read ({type(e).__name__}: {str(e)[:200]}); "
                f"moved to {where}, trying the one before it")
    raise RunFault(f"--resume: none of the checkpoints {steps} in {ckpt.dir} can be read; start again with --overwrite")


def train_bc_seeds(ac, subsets, seeds, steps: int):
    """BC for every seed on its expert subset, vmapped: (stacked params, metrics). Seed s
    trains with key ``PRNGKey(s + 10000)``."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.bc import BCConfig, train_bc

    eo, cnt = pad_stack([s.observations for s in subsets])
    ea, _ = pad_stack([s.actions for s in subsets])
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(list(seeds)) + 10_000)
    return jax.jit(jax.vmap(lambda k, o, x, c: train_bc(ac, BCConfig(steps=steps), k, o, x, c)))(keys, eo, ea, cnt)


def pad_stack(arrays):
    """Zero-pads ``[n_i, ...]`` arrays to a common length: (``[S, max n, ...]``, counts ``[S]``)."""
    import jax.numpy as jnp

    m = max(len(x) for x in arrays)
    out = np.stack([np.concatenate([x, np.zeros((m - len(x),) + x.shape[1:], x.dtype)]) for x in arrays])
    return jnp.asarray(out), jnp.asarray([len(x) for x in arrays], jnp.int32)


def _commit() -> str:
    from mboil_jax.experts import git_commit

    return git_commit()


def print_table(summary: dict) -> None:
    res = summary["results"]
    seeds = summary["seeds"]
    algos = [k for k in (*POLICY_TRAINING, "bc") if k in res]
    print("\n" + " | ".join(["seed"] + algos))
    for i, s in enumerate(seeds):
        print(" | ".join([str(s)] + [f"{res[a]['scores'][i]:.3f}" for a in algos]))
    print(" | ".join(["mean+-std"] + [f"{np.mean(res[a]['scores']):.3f}+-{np.std(res[a]['scores']):.3f}" for a in algos]))
    print(f"wall {summary['wall_s']:.0f} s on {summary['device']}")


def main(argv=None) -> None:
    import tyro

    cfg = tyro.cli(TrainConfig, args=argv)
    run_cli(lambda: run(cfg))


def run_cli(fn) -> None:
    """Runs ``fn()`` for a command line: bad input exits 2, a numerical fault 3, each
    with a one-line message and no traceback."""
    try:
        fn()
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except FloatingPointError as e:
        print(f"error: numerical fault: {e}", file=sys.stderr)
        sys.exit(3)
    except RunFault as e:
        print(f"error: run stopped: {e}", file=sys.stderr)
        sys.exit(3)


if __name__ == "__main__":
    main()
