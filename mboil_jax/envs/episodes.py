"""The one true-env episode loop: evaluation, experts, diagnose and data generation step
through it.

``run_episodes(env, act, obs)`` steps ``N`` copies of a vectorised env (``CpuVecEnv`` or
``GymnasiumEnv``, anything whose ``step(actions [N, a])`` returns a ``StepResult``) until
every copy has ended (terminated, or truncated by the task's time limit), or for
``max_steps`` steps. With ``reset_done``, ended copies are reset and keep running (data
collection: then ``max_steps`` is required).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np


class Episodes(NamedTuple):
    """``returns``, ``lengths`` ``[N]``: each copy's reward summed while alive and its step
    count; ``steps``: how many steps the loop ran."""

    returns: np.ndarray
    lengths: np.ndarray
    steps: int


def run_episodes(env, act: Callable, obs: np.ndarray, *, max_steps: int | None = None,
                 on_step: Callable | None = None, reset_done: Callable | None = None,
                 finite_check: str | None = None) -> Episodes:
    """Steps ``env`` from observations ``obs [N, d]``.

    ``act(obs [N, d], t) -> actions [N, a]``; ``on_step(t, obs, actions, result, alive)`` sees
    every step (``alive [N]``: the copies still in their episode before it);
    ``reset_done(done [N], next_obs [N, d]) -> obs [N, d]`` resets ended copies (every copy
    then stays alive). ``finite_check``: a label; non-finite observations raise
    ``FloatingPointError`` naming it and the step.
    """
    if reset_done is not None and max_steps is None:
        raise ValueError("run_episodes: reset_done needs max_steps (the copies never all end)")
    n = len(obs)
    returns, lengths = np.zeros(n), np.zeros(n, int)
    alive = np.ones(n, bool)
    t = 0
    while max_steps is None or t < max_steps:
        a = act(obs, t)
        res = env.step(a)
        if finite_check is not None and not np.all(np.isfinite(res.obs)):
            raise FloatingPointError(f"{finite_check}: the true env produced non-finite observations at step {t}")
        if on_step is not None:
            on_step(t, obs, a, res, alive)
        returns += res.reward * alive
        lengths += alive
        done = res.terminated | res.truncated
        t += 1
        if reset_done is not None:
            obs = reset_done(done, res.obs) if done.any() else res.obs
            continue
        alive = alive & ~done
        obs = res.obs
        if not alive.any():
            break
    return Episodes(returns, lengths, t)


class GymnasiumEnv:
    """One Gymnasium env seen as a batch of one copy (``step([1, a])`` -> ``StepResult`` of
    arrays ``[1, ...]``), so Gymnasium's own env runs through ``run_episodes``."""

    def __init__(self, env):
        self.env = env

    def reset(self, seed: int) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        return np.asarray(obs)[None]

    def step(self, actions):
        from mboil_jax.envs.cpu_env import StepResult

        obs, r, term, trunc, info = self.env.step(np.asarray(actions)[0])
        return StepResult(obs=np.asarray(obs)[None], reward=np.asarray([float(r)]),
                          terminated=np.asarray([bool(term)]), truncated=np.asarray([bool(trunc)]),
                          x_velocity=np.asarray([float(info.get("x_velocity", np.nan))]))
