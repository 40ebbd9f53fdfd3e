"""Does the discriminator do its job? Per-sample measurements on true-env episodes.

Its job in Algorithm 2: score expert-like states high and the policy's states low, so that
its reward ``r(s) = sigmoid(f(s))`` pulls the policy towards the expert's states. Measured
here on full episodes in the true env (C MuJoCo) from the task's initial states:

* ``auc(pos, neg)``: P(a random ``pos`` value > a random ``neg`` value), ties counted half.
* ``policy_episodes(env, act, episodes, noise, rng)``: every step's next state, the
  episode it belongs to and each episode's return, for a policy (or uniform random actions)
  with Gaussian action noise of std ``noise``.
* ``discriminator_report(disc, reward, expert_states, groups, ...)``: per group of episodes
  the reward's median and its AUC against held-out expert states, and over all episodes the
  Spearman correlation between an episode's mean reward and its true return.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from mboil_jax.run.model_error import percentiles, spearman


def auc(pos, neg) -> float:
    """P(a random element of ``pos`` > a random element of ``neg``), ties counted half."""
    pos, neg = np.asarray(pos, float).ravel(), np.sort(np.asarray(neg, float).ravel())
    if not len(pos) or not len(neg):
        raise ValueError(f"auc: both samples need values (got {len(pos)} and {len(neg)})")
    below, upto = np.searchsorted(neg, pos, "left"), np.searchsorted(neg, pos, "right")
    return float(np.mean(below + 0.5 * (upto - below)) / len(neg))


class Episodes(NamedTuple):
    """``states [M, d]``: every alive step's next state; ``episode [M]``: its episode's index;
    ``returns [E]`` and ``lengths [E]`` per episode."""

    states: np.ndarray
    episode: np.ndarray
    returns: np.ndarray
    lengths: np.ndarray


def policy_episodes(env_name: str, act: Callable | None, episodes: int, noise: float,
                    rng: np.random.Generator, max_steps: int = 1000) -> Episodes:
    """``episodes`` full episodes of ``act(obs [N, d]) -> [N, a]`` (None: uniform random actions)
    with N(0, ``noise``^2) added to each action (then clipped to [-1, 1]), from initial states
    drawn with ``rng``."""
    from mboil_jax.envs import make_cpu
    from mboil_jax.envs.episodes import run_episodes

    env = make_cpu(env_name, num_envs=episodes)
    keep: list[tuple] = []

    def act_noisy(obs, t):
        if act is None:
            a = rng.uniform(-1.0, 1.0, (episodes, env.action_size))
        else:
            a = np.asarray(act(obs.astype(np.float32)), np.float64)
            a = np.clip(a + noise * rng.standard_normal(a.shape), -1.0, 1.0) if noise > 0 else a
        return a.astype(np.float32)

    def record(t, obs, a, res, alive):
        keep.append((res.obs[alive], np.flatnonzero(alive)))

    try:
        qpos, qvel = env.sample_initial_state(rng, episodes)
        ep = run_episodes(env, act_noisy, env.reset_to(qpos, qvel), max_steps=max_steps, on_step=record,
                          finite_check=env_name)
    finally:
        env.close()
    states, idx = (np.concatenate(x) for x in zip(*keep))
    return Episodes(states.astype(np.float32), idx, np.asarray(ep.returns, float), np.asarray(ep.lengths))


def discriminator_report(reward: Callable, expert_states: np.ndarray, groups: dict[str, Episodes],
                         max_states: int = 20_000, seed: int = 0) -> dict:
    """``reward(states [M, d]) -> [M]``: the discriminator's reward. ``expert_states``: held-out
    expert states (episodes the run was not given). ``groups``: name -> ``Episodes``.

    Per group: episodes, mean return, the reward's 10th / 50th / 90th percentiles and
    ``auc_expert_vs_group`` (an expert state scores above the group's states with this
    probability; 0.5: no separation). Over all groups' episodes: ``spearman_episode_reward_return``,
    the rank correlation of each episode's mean reward with its true return, and the same
    within each group with at least 3 episodes (``spearman_within``). Rewards are evaluated on
    at most ``max_states`` states per set (drawn with ``seed``)."""
    rng = np.random.default_rng(seed)

    def sample(x):
        return x if len(x) <= max_states else x[rng.choice(len(x), max_states, replace=False)]

    r_expert = np.asarray(reward(sample(expert_states)), float)
    out = {"expert_heldout": {"states": int(len(r_expert)), **percentiles(r_expert)}, "groups": {}}
    ep_reward, ep_return = [], []
    for name, g in groups.items():
        r = np.asarray(reward(g.states), float)
        n = np.bincount(g.episode, minlength=len(g.returns))
        ok = n > 0
        per_ep = np.where(ok, np.bincount(g.episode, weights=r, minlength=len(g.returns)) / np.maximum(n, 1), np.nan)
        ep_reward += per_ep[ok].tolist()
        ep_return += g.returns[ok].tolist()
        out["groups"][name] = {
            "episodes": int(len(g.returns)), "return_mean": float(g.returns.mean()),
            "length_mean": float(g.lengths.mean()), "states": int(len(r)), **percentiles(r),
            "auc_expert_vs_group": auc(r_expert, sample(r)),
            "spearman_within": spearman(per_ep[ok], g.returns[ok]) if ok.sum() >= 3 else None,
            "episode_reward": per_ep.tolist(), "episode_return": g.returns.tolist()}
    out["spearman_episode_reward_return"] = spearman(ep_reward, ep_return)
    out["episodes"] = len(ep_reward)
    return out
