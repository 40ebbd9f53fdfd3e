"""Does U(s, a) track T_l's true error? Per-sample measurements on true-env transitions.

* ``true_transitions(env, act, qpos, qvel, horizon, rng)``: roll a policy (or uniform
  random actions) out in C MuJoCo from exactly restored states; every step's (s, a, s')
  with an ``alive`` mask (a transition counts up to and including the one that ends the
  episode).
* ``per_sample(dyn, model, obs, act, next_obs)``: the true one-step error
  ``||mean_elites T_l(s, a) - s'||_2`` and U(s, a) for every estimator, per sample.
* ``bound_fractions(dyn, model, obs, act)``: per output dimension, the fraction of inputs
  whose log-variance lies within 0.1 of its lower or upper bound (worst elite).
* ``rank_summary(u, err)``: Spearman rho(U, error) and U's 10th / 50th / 90th percentiles.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import numpy as np

BOUND_MARGIN = 0.1
"""a log-variance within this of a bound counts as pinned at it"""


class TrueTransitions(NamedTuple):
    """``obs``, ``actions``, ``next_obs`` ``[M, ...]``: the alive transitions, flattened over
    (step, start state), step-major and in start order within a step; ``step`` and ``start``
    ``[M]``: each transition's step within the rollout and the start state it came from."""

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    step: np.ndarray
    start: np.ndarray


def true_transitions(env_name: str, act: Callable | None, qpos, qvel, horizon: int,
                     rng: np.random.Generator) -> TrueTransitions:
    """Rolls ``act(obs [N, d]) -> [N, a]`` (None: uniform random actions in [-1, 1]) for
    ``horizon`` steps from ``qpos [N, nq]``, ``qvel [N, nv]`` in the true env. A start state
    whose episode terminates contributes its steps up to the terminating one."""
    from mboil_jax.envs import make_cpu
    from mboil_jax.envs.episodes import run_episodes

    n = len(qpos)
    env = make_cpu(env_name, num_envs=n)
    keep: list[tuple] = []

    def act_f32(obs, t):
        # float32 actions, as stored: the env steps with exactly the recorded action
        a = rng.uniform(-1.0, 1.0, (n, env.action_size)) if act is None else np.asarray(act(obs.astype(np.float32)))
        return a.astype(np.float32)

    def record(t, obs, a, res, alive):
        keep.append((obs[alive], a[alive], res.obs[alive], np.full(int(alive.sum()), t), np.flatnonzero(alive)))

    try:  # restored states start their time limit afresh, so within ``horizon`` only terminations end them
        run_episodes(env, act_f32, env.reset_to(qpos, qvel), max_steps=horizon, on_step=record, finite_check=env_name)
    finally:
        env.close()
    o, a, o2, step, start = (np.concatenate(x) for x in zip(*keep))
    return TrueTransitions(o.astype(np.float32), a.astype(np.float32), o2.astype(np.float32), step, start)


@functools.lru_cache(maxsize=32)
def _error_and_u_fn(dyn, names: tuple):
    """One compiled ``(model, obs, act, next_obs) -> (error [N], {estimator: U [N]})`` per
    ``Dynamics`` and estimator set: the model is an argument, not a compiled-in constant."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def fn(model, o, a, o2):
        pred = dyn.predict(model, o, a)
        err = jnp.linalg.norm(o + pred.mean.mean(0) - o2, axis=-1)
        return err, {k: dyn.uncertainty(pred, k) for k in names}

    return fn


def per_sample(dyn, model, obs, act, next_obs, estimators=None, batch: int = 8192) -> dict:
    """``{"error": [M], "u": {estimator: [M]}}``: the elite-mean one-step error in state units
    and every estimator's U on the same inputs (batched to bound memory)."""
    import jax.numpy as jnp

    from mboil_jax.method.dynamics import UNCERTAINTY

    names = tuple(estimators or UNCERTAINTY)
    fn = _error_and_u_fn(dyn, names)
    errs, us = [], []
    for i in range(0, len(obs), batch):
        e, u = fn(model, *(jnp.asarray(x[i:i + batch]) for x in (obs, act, next_obs)))
        errs.append(np.asarray(e))
        us.append({k: np.asarray(v) for k, v in u.items()})
    return {"error": np.concatenate(errs), "u": {k: np.concatenate([u[k] for u in us]) for k in names}}


def bound_fractions(dyn, model, obs, act) -> dict:
    """Per output dimension ``[d]``: the largest fraction, over the elites, of the inputs
    whose log-variance is within ``BOUND_MARGIN`` of the upper / lower bound."""
    import jax
    import jax.numpy as jnp

    elites = np.asarray(model.elites)
    params = jax.tree_util.tree_map(lambda p: p[elites], model.params)
    x = (jnp.concatenate([jnp.asarray(obs), jnp.asarray(act)], -1) - model.norm.in_mean) / model.norm.in_std
    _, logvar = dyn.apply_members(params, x)
    logvar = np.asarray(logvar)  # [E, M, d]
    hi = np.asarray(params["params"]["max_logvar"])[:, None, :]
    lo = np.asarray(params["params"]["min_logvar"])[:, None, :]
    upper = (hi - logvar < BOUND_MARGIN).mean(1).max(0)
    lower = (logvar - lo < BOUND_MARGIN).mean(1).max(0)
    return {"upper": upper, "lower": lower, "either": np.maximum(upper, lower),
            "max_logvar_mean": float(hi.mean()), "min_logvar_mean": float(lo.mean())}


def spearman(x, y) -> float:
    """Spearman rank correlation (average ranks for ties; 0 where either input is constant)."""
    from scipy.stats import rankdata

    rx, ry = rankdata(x), rankdata(y)
    if rx.std() == 0 or ry.std() == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])


def percentiles(x) -> dict:
    """``x``'s 10th / 50th / 90th percentiles as {"p10", "p50", "p90"}."""
    p10, p50, p90 = (float(v) for v in np.percentile(x, [10, 50, 90]))
    return {"p10": p10, "p50": p50, "p90": p90}


def rank_summary(u, err) -> dict:
    """Spearman rho(U, error), U's 10th / 50th / 90th percentiles and their 90/10 ratio."""
    p = percentiles(u)
    return {"spearman": spearman(u, err), **p,
            "p90_p10": p["p90"] / p["p10"] if p["p10"] > 0 else float("inf"), "n": int(len(u))}
