"""True-env evaluation (C MuJoCo) of stacked per-seed policies, and normalised scores.

Normalised score = (return - random) / (expert - random), with both references read
from the shipped policy manifest of the env (random = 0, expert = 1).
"""

from __future__ import annotations

import numpy as np


def evaluate_seeds(env_name: str, act_fn, params, num_seeds: int, episodes: int, seed: int = 0) -> np.ndarray:
    """Returns ``[S, episodes]`` of full episodes with deterministic actions.

    ``act_fn(params [S, ...], obs [S, episodes, d]) -> [S, episodes, a]`` (jitted, vmapped).
    """
    from mboil_jax.envs import make_cpu

    env = make_cpu(env_name, num_envs=num_seeds * episodes)
    rng = np.random.default_rng(seed)
    obs = env.reset(rng)
    ret = np.zeros(num_seeds * episodes)
    alive = np.ones(num_seeds * episodes, bool)
    for _ in range(env.spec.max_episode_steps):
        a = np.asarray(act_fn(params, obs.reshape(num_seeds, episodes, -1).astype(np.float32)))
        res = env.step(a.reshape(num_seeds * episodes, -1))
        if not np.all(np.isfinite(res.obs)):
            raise FloatingPointError("evaluation: the true env produced non-finite observations")
        ret += res.reward * alive
        alive &= ~(res.terminated | res.truncated)
        obs = res.obs
        if not alive.any():
            break
    env.close()
    return ret.reshape(num_seeds, episodes)


def reference_returns(env_name: str) -> tuple[float, float]:
    """(random, expert) mean returns from the shipped manifest."""
    from mboil_jax.policies import load_manifest

    man = load_manifest(env_name)
    return float(man["random"]["return_mean"]), float(man["expert"]["return_mean"])


def normalise(returns, ref: tuple[float, float]):
    lo, hi = ref
    return (np.asarray(returns) - lo) / (hi - lo)
