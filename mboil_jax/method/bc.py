"""Behavioural cloning: the same actor as Algorithm 2, trained on expert (s, a) only.

``train_bc`` is pure and vmappable over seeds: a fixed budget of ``steps`` minibatch
Adam steps on -log pi(a_E | s_E) (or the MSE of the mean), no early stopping;
``bc_init`` / ``bc_advance`` are the same steps in chunks (``bc_lanes``: every lane, vmapped,
for a run that saves its progress between chunks).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mboil_jax.method.lanes import LaneTraining
from mboil_jax.method.ppo import EXPERT_ACTION_CLIP, ActorCritic, PolicyParams, log_prob


@dataclasses.dataclass(frozen=True)
class BCConfig:
    steps: int = 5000
    batch: int = 256
    lr: float = 1e-3
    loss: str = "nll"
    """'nll' or 'mse'"""
    valid_every: int = 100


def bc_loss(ac: ActorCritic, loss: str, params: PolicyParams, obs, act):
    """BC loss of the actor on expert ``obs [N, d]``, ``act [N, a]`` (actions clipped to
    +-EXPERT_ACTION_CLIP): 'nll' (mean negative log-likelihood) or 'mse'; also PPO's BC term."""
    act = jnp.clip(act, -EXPERT_ACTION_CLIP, EXPERT_ACTION_CLIP)
    mean, std = ac.dist(params, obs)
    if loss == "nll":
        return -jnp.mean(log_prob(mean, std, act))
    return jnp.mean(jnp.sum((mean - act) ** 2, -1))


class BCState(NamedTuple):
    """One lane's BC training state."""

    params: PolicyParams
    opt_state: optax.OptState


def bc_init(ac: ActorCritic, cfg: BCConfig, key) -> BCState:
    """The state before step 0 (``key`` is the lane's training key, as for ``train_bc``)."""
    params = ac.init(jax.random.split(key)[0])
    return BCState(params, optax.adam(cfg.lr).init(params))


def bc_advance(ac: ActorCritic, cfg: BCConfig, key, state: BCState, start, num: int, expert_obs, expert_act,
               count=None, valid_obs=None, valid_act=None):
    """Steps ``start .. start + num - 1`` of the ``cfg.steps`` (``num`` static, ``start`` may be
    traced): step i uses the i-th of ``cfg.steps`` keys split from ``key``, so any division of
    the steps into chunks gives the result of one call. Trains on the first ``count`` rows of
    ``expert_obs [N, d]`` / ``expert_act [N, a]`` (all if None). Returns (state, metrics with
    per-step train loss ``[num]`` and, when a validation split is given, validation loss ``[num]``)."""
    opt = optax.adam(cfg.lr)
    n = expert_obs.shape[0] if count is None else count
    keys = jax.lax.dynamic_slice_in_dim(jax.random.split(jax.random.split(key)[1], cfg.steps), start, num)

    def body(st: BCState, xs):
        k, i = xs
        idx = jax.random.randint(k, (cfg.batch,), 0, n)
        loss, g = jax.value_and_grad(lambda q: bc_loss(ac, cfg.loss, q, expert_obs[idx], expert_act[idx]))(st.params)
        upd, o = opt.update(g, st.opt_state, st.params)
        p = optax.apply_updates(st.params, upd)
        out = {"train_loss": loss}
        if valid_obs is not None:  # every valid_every steps (NaN elsewhere)
            out["valid_loss"] = jax.lax.cond((i + 1) % cfg.valid_every == 0,
                                             lambda q: bc_loss(ac, cfg.loss, q, valid_obs, valid_act),
                                             lambda q: jnp.asarray(jnp.nan, jnp.float32), p)
        return BCState(p, o), out

    return jax.lax.scan(body, state, (keys, start + jnp.arange(num)))


def train_bc(ac: ActorCritic, cfg: BCConfig, key, expert_obs, expert_act, count=None, valid_obs=None, valid_act=None):
    """All ``cfg.steps`` from a fresh init (see ``bc_advance``). Returns (policy params, metrics
    with per-step train loss ``[steps]`` and, when a validation split is given, validation loss ``[steps]``)."""
    state, metrics = bc_advance(ac, cfg, key, bc_init(ac, cfg, key), 0, cfg.steps, expert_obs, expert_act, count,
                                valid_obs, valid_act)
    return state.params, metrics


def bc_lanes(ac: ActorCritic, subsets, seeds, steps: int) -> LaneTraining:
    """BC for every seed (lane) on its expert subset, vmapped, in chunks of steps. Seed s trains
    with key ``PRNGKey(s + 10000)``."""
    from mboil_jax.method.lanes import pad_stack

    cfg = BCConfig(steps=steps)
    eo, cnt = pad_stack([s.observations for s in subsets])
    ea, _ = pad_stack([s.actions for s in subsets])
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(list(seeds)) + 10_000)
    init = jax.jit(jax.vmap(lambda k: bc_init(ac, cfg, k)))
    advance = jax.jit(jax.vmap(lambda k, st, start, o, x, c, num: bc_advance(ac, cfg, k, st, start, num, o, x, c),
                               in_axes=(0, 0, None, 0, 0, 0, None)), static_argnums=6)

    def record(last):
        return {"final_train_loss": np.asarray(last["train_loss"]).tolist(), "steps": steps}

    return LaneTraining(steps=steps, init=lambda: init(keys),
                        advance=lambda st, start, num: advance(keys, st, jnp.asarray(start, jnp.int32), eo, ea, cnt,
                                                               num),
                        policy=lambda st: st.params, record=record)


def train_bc_seeds(ac, subsets, seeds, steps: int):
    """BC for every seed on its expert subset, vmapped, in one call: (stacked params, metrics
    ``{name: [S, steps]}``)."""
    t = bc_lanes(ac, subsets, seeds, steps)
    state, metrics = t.advance(t.init(), 0, steps)
    return t.policy(state), metrics
