"""Expert-trajectory selection."""

from __future__ import annotations

import numpy as np

from mboil_jax.data.schema import Dataset


def episode_slices(ds: Dataset) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` row ranges of the episodes, in order."""
    ep = ds.episode
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ep) != 0) + 1])
    stops = np.concatenate([starts[1:], [len(ep)]])
    return list(zip(starts.tolist(), stops.tolist()))


def select_trajectories(expert: Dataset, n: int, seed: int) -> Dataset:
    """``n`` whole expert trajectories, chosen by ``seed``.

    Trajectories are drawn without replacement from a fixed permutation of the
    episodes: seed s takes positions ``[s*n, s*n + n)`` (mod the episode count), so
    with ``n = 1`` seeds 0, 1, 2, ... get different trajectories, and in general the
    subsets of different seeds are disjoint while the dataset has enough episodes.
    """
    slices = episode_slices(expert)
    if n < 1:
        raise ValueError(f"expert_trajs must be >= 1, got {n}")
    if n > len(slices):
        raise ValueError(f"asked for {n} expert trajectories but the expert dataset holds {len(slices)}")
    order = np.random.default_rng(12345).permutation(len(slices))
    pos = (seed * n + np.arange(n)) % len(slices)
    chosen = sorted(order[pos].tolist())
    idx = np.concatenate([np.arange(*slices[i]) for i in chosen])
    out = expert.subset(idx)
    out.meta = dict(expert.meta, selected_episodes=chosen, selection_seed=seed)
    return out
