"""Rollouts in the true environment (MJX), shaped like model rollouts.

``true_env_rollout`` is the Adversarial-IL baseline's replacement for
``Dynamics.rollout``: the same ``Rollout`` ``[H, N, ...]`` fields, with U = 0 and the
env's own termination; start states are full simulator states ``concat(qpos, qvel)``
(from dataset rows via ``reset_to``).

``true_env_episodes`` is the authors' public variant (``rollout_real_ppo`` in
jpark0315/sample-efficient-IL): episodes from the env's own reset distribution d0, each copy
reset when its episode ends and stepped on, so an epoch holds whole episodes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mboil_jax.method.dynamics import Rollout


def true_env_rollout(env, policy_apply, policy_params, start_qpos_qvel, horizon: int, key) -> Rollout:
    """``start_qpos_qvel [N, nq + nv]``; ``env`` an ``MjxEnv``."""
    nq = env.nq
    state = jax.vmap(env.reset_to)(start_qpos_qvel[:, :nq], start_qpos_qvel[:, nq:])

    def body(carry, k):
        st, alive = carry
        obs = st.obs
        act, aux = policy_apply(policy_params, obs, k)
        nxt = jax.vmap(env.step)(st, act)
        term = jnp.logical_and(nxt.done > 0.5, alive)
        valid = alive
        alive = jnp.logical_and(alive, nxt.done < 0.5)
        return (nxt, alive), (obs, act, nxt.obs, term, valid, aux)

    n = start_qpos_qvel.shape[0]
    (_, alive), (obs, act, nxt, term, valid, aux) = jax.lax.scan(
        body, (state, jnp.ones((n,), bool)), jax.random.split(key, horizon))
    truncated = jnp.zeros_like(term).at[-1].set(alive)
    return Rollout(obs, act, nxt, jnp.zeros(term.shape, obs.dtype), term, truncated, valid, aux)


def true_env_episodes(env, policy_apply, policy_params, num_envs: int, length: int, key) -> Rollout:
    """``num_envs`` copies of ``env`` (an ``MjxEnv``) reset from d0 (``env.reset``) and stepped
    ``length`` steps; a copy whose episode terminates is reset from d0 and steps on. Every
    field ``[length, num_envs, ...]``; every step is valid; ``terminated[t]`` where an episode
    ended unhealthy at step t, ``truncated`` at the last step for copies alive there (GAE
    bootstraps from ``next_obs[-1]``). ``obs[t + 1] == next_obs[t]`` except after a terminated
    step, where ``obs[t + 1]`` is the next episode's first state (GAE does not bootstrap across
    a termination, so the critic's ``V(obs[t + 1])`` is never used there). ``length`` must not
    exceed the task's episode limit, so no episode reaches that limit before the last step."""
    limit = env.spec.max_episode_steps
    if not 1 <= length <= limit:
        raise ValueError(f"true_env_episodes: length must be in [1, {limit}] (the task's episode limit), got {length}")
    k0, key = jax.random.split(key)
    reset = jax.vmap(env.reset)
    state = reset(jax.random.split(k0, num_envs))

    def body(st, k):
        k_act, k_reset = jax.random.split(k)
        obs = st.obs
        act, aux = policy_apply(policy_params, obs, k_act)
        nxt = jax.vmap(env.step)(st, act)
        term = nxt.done > 0.5

        def restart(s):
            fresh = reset(jax.random.split(k_reset, num_envs))
            return jax.tree_util.tree_map(
                lambda f, x: jnp.where(term.reshape(term.shape + (1,) * (x.ndim - 1)), f, x), fresh, s)

        carry = jax.lax.cond(term.any(), restart, lambda s: s, nxt)
        return carry, (obs, act, nxt.obs, term, aux)

    _, (obs, act, nxt, term, aux) = jax.lax.scan(body, state, jax.random.split(key, length))
    truncated = jnp.zeros_like(term).at[-1].set(jnp.logical_not(term[-1]))
    valid = jnp.ones_like(term)
    return Rollout(obs, act, nxt, jnp.zeros(term.shape, obs.dtype), term, truncated, valid, aux)
