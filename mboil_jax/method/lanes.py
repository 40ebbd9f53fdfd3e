"""Lanes: every (cell, seed) pair of a run is one lane of the vmapped computation. Per-lane
arrays are zero-padded to a common length; per-lane results are sliced back per cell."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np


PER_LANE_KEYS = ("scores", "returns", "final_train_loss", "model_fits", "uncertainty_mean")


def slice_lanes(res, idx: list[int], S: int):
    """A result dict restricted to lanes ``idx``: the per-lane lists (``PER_LANE_KEYS``,
    also inside each entry of ``evals``) are sliced; everything else is kept."""
    out = {}
    for k, v in res.items():
        if k in PER_LANE_KEYS and isinstance(v, list) and v:  # (advil fits no model: [])
            assert len(v) == S, (k, len(v), S)
            out[k] = [v[j] for j in idx]
        elif k == "evals":
            out[k] = [slice_lanes(e, idx, S) for e in v]
        else:
            out[k] = v
    return out


def pad_stack(arrays):
    """Zero-pads ``[n_i, ...]`` arrays to a common length: (``[S, max n, ...]``, counts ``[S]``)."""
    import jax.numpy as jnp

    m = max(len(x) for x in arrays)
    out = np.stack([np.concatenate([x, np.zeros((m - len(x),) + x.shape[1:], x.dtype)]) for x in arrays])
    return jnp.asarray(out), jnp.asarray([len(x) for x in arrays], jnp.int32)


class LaneTraining(NamedTuple):
    """A dataset-only policy trainer of every lane, run in chunks of steps (BC, weighted BC):
    ``init() -> state`` (every lane's, stacked), ``advance(state, start, num) -> (state,
    metrics {name: [S, num]})`` runs steps ``start .. start + num - 1`` of ``steps`` (any split
    into chunks gives the same state), ``policy(state) -> params [S, ...]`` and ``record(last)
    -> dict`` (the result's training fields from the last step's metrics ``{name: [S]}``)."""

    steps: int
    init: Callable[[], Any]
    advance: Callable[[Any, int, int], tuple]
    policy: Callable[[Any], Any]
    record: Callable[[dict], dict]
