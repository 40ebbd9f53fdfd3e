"""A model-based run's algorithm and its per-lane ``EpochData`` (models, expert data, start
states, penalty and BC weights), built from the run's config and its ``Variant``."""

from __future__ import annotations

import dataclasses
import os
import shutil

import numpy as np

from mboil_jax.errors import UserError
from mboil_jax.method.lanes import pad_stack
from mboil_jax.method.variants import variant
from mboil_jax.run.inputs import episode_envs
from mboil_jax.run.lane_models import dynamics_config, fit_lane_models


def prepare_model_based(cfg, expert, behaviour, subsets, ac, task, say, run_dir=None):
    """Fits (or loads) T_l per expert subset and builds the algorithm and its per-seed
    ``EpochData``: returns (algo, data, fit_infos). Shared by the trainer and sweeps."""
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
    models, fit_infos = fit_lane_models(cfg, dyn, behaviour, subsets if v.fits_model else [], say)
    if models and run_dir is not None:
        from mboil_jax.run.checkpoint import save_tree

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
                      true_env=envs.make(cfg.env) if v.rollouts == "true_env" else None)
    return algo, data, fit_infos
