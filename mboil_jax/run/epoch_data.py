"""A model-based run's algorithm and its per-lane ``EpochData`` (models, expert data, start
states, penalty and BC weights), built from the run's config and its ``Variant``."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil

import numpy as np

from mboil_jax.errors import UserError
from mboil_jax.method.lanes import pad_stack
from mboil_jax.method.variants import variant
from mboil_jax.run.inputs import episode_envs
from mboil_jax.run.lane_models import dynamics_config, fit_lane_models


def episode_starts(ds) -> np.ndarray:
    """``[rows]`` bool: the rows that begin an episode."""
    return np.r_[True, ds.episode[1:] != ds.episode[:-1]]


def start_pools(modes: list[str], shared_rows, own_rows: list, shared_first, own_first: list) -> dict:
    """Each lane's start-state pools for its mode (``modes[i]``, one of ``START_STATES``; no
    'behaviour' without ``shared_rows``). ``shared_rows [P, d]``: the behaviour data's start
    rows (None without behaviour data), ``own_rows[i] [Q_i, d]``: lane i's expert subset's;
    ``shared_first`` / ``own_first[i]``: which of them begin an episode. Returns ``shared``
    (the rows the lanes share: the behaviour data's episode starts where a lane is 'initial',
    then all its rows where one needs them), per lane ``shared_lo`` / ``shared_count`` (its
    range in ``shared``; 0 rows for 'expert' and 'arbitrary'), ``own`` (its own pool: its
    subset's episode starts for 'initial', else all its rows) and ``box_lo`` / ``box_hi``
    (the box of the behaviour and own rows, 'arbitrary'). A batch of one mode gets the layout a
    cell of that mode gets alone."""
    blocks, lo = [], {}
    if "initial" in modes:
        first = shared_rows[shared_first] if shared_rows is not None else own_rows[0][own_first[0]][:1]
        lo["initial"] = (0, len(first))
        blocks.append(first)
    if shared_rows is not None and (set(modes) - {"initial"} or not blocks):
        lo["rows"] = (sum(len(b) for b in blocks), len(shared_rows))
        blocks.append(shared_rows)
    if not blocks:  # no behaviour data and no lane that reads it
        blocks.append(own_rows[0][:1])
    shared = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
    box_rows = [own if shared_rows is None else np.concatenate([shared_rows, own]) for own in own_rows]
    ranges = [lo["initial"] if m == "initial" else lo["rows"] if m == "behaviour" else (0, 0) for m in modes]
    return {"shared": shared, "shared_lo": [r[0] for r in ranges], "shared_count": [r[1] for r in ranges],
            "own": [own[first] if m == "initial" else own for m, own, first in zip(modes, own_rows, own_first)],
            "box_lo": [b.min(0) for b in box_rows], "box_hi": [b.max(0) for b in box_rows]}


MODEL_FITS = "model_fits.json"  # beside run_dir/models: the fit record of each lane's T_l


def resumed_models(cfg, dyn, behaviour, subsets, run_dir, say):
    """For ``--resume`` of a run with a checkpoint: the T_l it trained with (``run_dir/models``)
    and their fit records (``run_dir/model_fits.json``), so the resumed epochs use the same
    models wherever they run (a refit on another machine, or again on a GPU, is not
    bit-identical). A run directory from before the fit records were kept gets U_ref measured
    again on the saved models. None where there is nothing to resume from."""
    from mboil_jax.run.checkpoint import Checkpointer
    from mboil_jax.run.load import lane, load_models

    if run_dir is None or not cfg.resume or not os.path.isdir(os.path.join(run_dir, "models")):
        return None
    ck = Checkpointer(run_dir)
    step = ck.latest_step()
    ck.close()
    if step is None:
        return None
    stacked = load_models(run_dir)
    S = len(subsets)
    if stacked.holdout_mse.shape[0] != S:
        raise UserError(f"--resume: {run_dir}/models holds {stacked.holdout_mse.shape[0]} lanes' models, the run has {S}")
    models = [lane(stacked, i) for i in range(S)]
    path = os.path.join(run_dir, MODEL_FITS)
    if os.path.exists(path):
        with open(path) as f:
            fit_infos = json.load(f)
    else:
        from mboil_jax.data.schema import concat
        from mboil_jax.run.lane_models import penalty_reference

        fit_infos = [dict(penalty_reference(cfg, dyn, m, sub if behaviour is None else concat([behaviour, sub]), say),
                          holdout_mse_elites=float(np.asarray(m.holdout_mse)[np.asarray(m.elites)].mean()),
                          source=f"{run_dir}/models: the earlier process kept no fit record; U_ref measured again")
                     for m, sub in zip(models, subsets)]
    say(f"dynamics: resuming at epoch {step} with the models this run trained with ({run_dir}/models)")
    return models, fit_infos


def prepare_model_based(cfg, expert, behaviour, subsets, ac, task, say, run_dir=None, start_modes=None):
    """Fits (or loads) T_l per expert subset and builds the algorithm and its per-seed
    ``EpochData``: returns (algo, data, fit_infos). Shared by the trainer and sweeps.
    ``start_modes``: each lane's start-state mode (default ``cfg.start_states`` for all)."""
    import jax
    import jax.numpy as jnp

    from mboil_jax import envs
    from mboil_jax.method.algorithms import Algorithm2, EpochConfig, EpochData
    from mboil_jax.method.discriminator import DiscConfig
    from mboil_jax.method.dynamics import Dynamics
    from mboil_jax.method.ppo import PPOConfig

    S = len(cfg.seeds)
    v = variant(cfg.algo)
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    dyn = Dynamics(d, a, dynamics_config(cfg), task=task)
    saved = resumed_models(cfg, dyn, behaviour, subsets, run_dir, say) if v.fits_model else None
    if saved is not None:
        models, fit_infos = saved
    else:
        models, fit_infos = fit_lane_models(cfg, dyn, behaviour, subsets if v.fits_model else [], say)
    if models and run_dir is not None and saved is None:
        from mboil_jax.run.checkpoint import save_tree
        from mboil_jax.util.io import atomic_write_json

        model_dir = os.path.join(run_dir, "models")
        if os.path.exists(model_dir):
            shutil.rmtree(model_dir)
        save_tree(model_dir, {"models": jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)})
        atomic_write_json(os.path.join(run_dir, MODEL_FITS), fit_infos)
    if fit_infos:
        say(f"dynamics: holdout MSE (elites, normalised) {[round(f['holdout_mse_elites'], 4) for f in fit_infos]}")
        if cfg.penalty_scale == "data":
            say(f"penalty: U_ref (mean {cfg.penalty} U on each model's training data, state units) "
                f"{[round(f['penalty_ref'], 4) for f in fit_infos]}; reward = score - {cfg.penalty_coef} * U / U_ref")
    modes = list(start_modes or [cfg.start_states] * S)
    if behaviour is None and "behaviour" in modes:
        say("start states: no behaviour data, 'behaviour' falls back to 'expert'")
        modes = ["expert" if m == "behaviour" else m for m in modes]
    stack = lambda xs: jnp.stack([jnp.asarray(x) for x in xs])  # noqa: E731

    def rows(ds):
        """Start-state rows: observations (model rollouts) or qpos|qvel (true-env rollouts)."""
        if v.rollouts == "model":
            return ds.observations
        if ds.qpos is None or ds.qvel is None:
            raise UserError(f"--algo {cfg.algo} starts the true env from dataset states and needs 'qpos'/'qvel' in the "
                            "datasets; these have none (e.g. Minari imports)")
        return np.concatenate([ds.qpos, ds.qvel], -1).astype(np.float32)

    pools = start_pools(modes, None if behaviour is None else rows(behaviour), [rows(s) for s in subsets],
                        None if behaviour is None else episode_starts(behaviour), [episode_starts(s) for s in subsets])
    expert_obs, expert_count = pad_stack([s.observations for s in subsets])
    start_seed, start_seed_count = pad_stack(pools["own"])
    data = EpochData(
        model=jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models) if models else None,
        expert_obs=expert_obs,
        expert_act=pad_stack([s.actions for s in subsets])[0],
        expert_next_obs=pad_stack([s.next_observations for s in subsets])[0],
        expert_count=expert_count,
        start_seed=start_seed, start_seed_count=start_seed_count, start_shared=jnp.asarray(pools["shared"]),
        box_lo=stack(pools["box_lo"]), box_hi=stack(pools["box_hi"]),
        start_box=jnp.asarray([m == "arbitrary" for m in modes]),
        start_shared_lo=jnp.asarray(pools["shared_lo"], jnp.int32),
        start_shared_count=jnp.asarray(pools["shared_count"], jnp.int32),
        penalty_coef=jnp.asarray([cfg.penalty_coef / (f["penalty_ref"] if cfg.penalty_scale == "data" else 1.0)
                                  if v.penalised else 0.0 for f in (fit_infos or [{}] * S)], jnp.float32),
        bc_coef=jnp.full((S,), cfg.bc_coef if v.bc_term else 0.0, jnp.float32),
    )
    epoch_cfg = EpochConfig(horizon=cfg.horizon, rollouts=cfg.rollouts, start_states=modes[0])  # lanes: data.start_box
    reward_model = None
    if v.reward == "reward_model":
        from mboil_jax.method.reward_model import RewardModel

        reward_model = RewardModel(d, a)
        rp, rmse = reward_model.fit(behaviour.observations, behaviour.actions, behaviour.next_observations,
                                    behaviour.rewards, jax.random.PRNGKey(7))
        say(f"reward model: train MSE {rmse:.4f} (reward units)")
        data = data.replace(reward_params=jax.tree_util.tree_map(lambda x: jnp.stack([x] * S), rp))
    n_envs, n_steps = episode_envs(cfg)
    epoch_cfg = dataclasses.replace(epoch_cfg, disc_input=v.disc_input, use_disc=v.reward == "discriminator",
                                    episode_envs=n_envs, episode_length=n_steps)
    algo = Algorithm2(d, a, dyn, ac, epoch_cfg, PPOConfig(),
                      DiscConfig(loss=cfg.disc_loss, clip=cfg.disc_clip), reward_model=reward_model,
                      true_env=envs.make_true_env(cfg.env, cfg.true_env_sim) if v.rollouts == "true_env" else None)
    return algo, data, fit_infos
