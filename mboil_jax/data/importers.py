"""Importers: local D4RL HDF5 files and Minari dataset folders -> our format.

D4RL files keep ``observations, actions, rewards, terminals, timeouts`` at the top level
and qpos/qvel under ``infos/qpos``, ``infos/qvel``; older files lack
``next_observations``: it is rebuilt from row order within each episode, the last row of
an episode is dropped unless it is a termination (whose next observation is taken from
the following row, as D4RL's own ``qlearning_dataset`` does). D4RL data come from older
simulator versions than the v5 tasks, so scores on them are indicative.

Minari episodes carry T+1 observations and no qpos/qvel: those fields stay absent and
features that need them (starting the true env from dataset states) say so.
"""

from __future__ import annotations

import os

import numpy as np

from mboil_jax.data.schema import Dataset, DatasetError


def _require(path, f, key):
    if key not in f:
        raise DatasetError(path, key, "to be present in the D4RL file (missing key)")
    return np.asarray(f[key])


def from_d4rl_hdf5(path: str) -> Dataset:
    import h5py

    if not os.path.exists(path):
        raise DatasetError(path, "<file>", "an existing D4RL HDF5 file (not found)")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(path, "<file>", f"a readable HDF5 file ({e})") from None
    with f:
        obs = _require(path, f, "observations").astype(np.float32)
        act = _require(path, f, "actions").astype(np.float32)
        rew = _require(path, f, "rewards").astype(np.float32).reshape(-1)
        term = _require(path, f, "terminals").astype(bool).reshape(-1)
        tout = np.asarray(f["timeouts"]).astype(bool).reshape(-1) if "timeouts" in f else np.zeros(len(rew), bool)
        qpos = np.asarray(f["infos/qpos"], np.float64) if "infos/qpos" in f else None
        qvel = np.asarray(f["infos/qvel"], np.float64) if "infos/qvel" in f else None
        nxt = np.asarray(f["next_observations"], np.float32) if "next_observations" in f else None
    n = len(rew)
    for k, v in (("observations", obs), ("actions", act), ("terminals", term), ("timeouts", tout)):
        if len(v) != n:
            raise DatasetError(path, k, f"{n} rows like 'rewards', got {len(v)}")
    ends = term | tout
    ends[-1] = True
    episode = np.concatenate([[0], np.cumsum(ends[:-1])]).astype(np.int32)
    if nxt is None:
        keep = np.ones(n, bool)
        last = np.r_[episode[1:] != episode[:-1], True]
        keep[last & ~term] = False  # no next observation for a timeout / data-end row
        nxt = np.concatenate([obs[1:], obs[-1:]], 0)
        sel = np.flatnonzero(keep)
        obs, act, rew, term, tout, nxt, episode = (x[sel] for x in (obs, act, rew, term, tout, nxt, episode))
        qpos = qpos[sel] if qpos is not None else None
        qvel = qvel[sel] if qvel is not None else None
        # the new last row of each cut episode is now a time-limit end
        last = np.r_[episode[1:] != episode[:-1], True]
        tout = tout | (last & ~term)
    _, episode = np.unique(episode, return_inverse=True)
    if not np.all(np.isfinite(obs)):
        raise DatasetError(path, "observations", "finite values")
    return Dataset(observations=obs, actions=np.clip(act, -1.0, 1.0), next_observations=nxt, rewards=rew,
                   terminals=term, timeouts=tout, episode=episode.astype(np.int32), qpos=qpos, qvel=qvel,
                   meta={"source": os.path.abspath(path), "source_format": "d4rl-hdf5"})


def from_minari(path: str) -> Dataset:
    """A local Minari dataset folder (``data/main_data.hdf5`` with ``episode_*`` groups)."""
    import h5py

    data_file = os.path.join(path, "data", "main_data.hdf5") if os.path.isdir(path) else path
    if not os.path.exists(data_file):
        raise DatasetError(path, "<file>", "a Minari dataset folder holding data/main_data.hdf5 (not found)")
    parts = {k: [] for k in ("obs", "act", "next", "rew", "term", "tout", "ep")}
    with h5py.File(data_file, "r") as f:
        names = sorted((k for k in f.keys() if k.startswith("episode_")), key=lambda s: int(s.split("_")[1]))
        if not names:
            raise DatasetError(data_file, "episode_*", "at least one episode group")
        for i, name in enumerate(names):
            g = f[name]
            for key in ("observations", "actions", "rewards", "terminations", "truncations"):
                if key not in g:
                    raise DatasetError(data_file, f"{name}/{key}", "to be present (missing key)")
            o = np.asarray(g["observations"], np.float32)
            a = np.asarray(g["actions"], np.float32)
            t = len(a)
            if len(o) != t + 1:
                raise DatasetError(data_file, f"{name}/observations", f"T+1 = {t + 1} rows for {t} actions, got {len(o)}")
            parts["obs"].append(o[:-1])
            parts["next"].append(o[1:])
            parts["act"].append(a)
            parts["rew"].append(np.asarray(g["rewards"], np.float32))
            term = np.asarray(g["terminations"], bool)
            tout = np.asarray(g["truncations"], bool)
            tout[-1] = tout[-1] or not term[-1]
            parts["term"].append(term)
            parts["tout"].append(tout)
            parts["ep"].append(np.full(t, i, np.int32))
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return Dataset(observations=cat["obs"], actions=np.clip(cat["act"], -1, 1), next_observations=cat["next"],
                   rewards=cat["rew"], terminals=cat["term"], timeouts=cat["tout"], episode=cat["ep"],
                   meta={"source": os.path.abspath(path), "source_format": "minari"})
