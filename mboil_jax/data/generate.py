"""Deterministic dataset generation from the shipped policies, in C MuJoCo (batched).

* ``expert``: full episodes of the expert acting as a SAC demonstrator does, with sampled
  actions ``a = tanh(mean + std * eps)`` (executed and stored; the dataset's sidecar
  reports the policy's std and the executed actions' deviation from ``tanh(mean)``), from
  Gymnasium's reset distribution: the demonstrations of the tables.
* ``expert_det``: the same with the deterministic action ``a = tanh(mean)`` (the mode the
  score normaliser's expert return is measured in).
* ``w``: ``size`` transitions from the shipped learning-curve policies in training
  order (sampled actions), an equal share each: what a slow learner's buffer holds.
* ``n``: ``size`` transitions of uniform random actions, with resets.
* ``mix``: the literature's imperfect data (DemoDICE, DWBC): ``size`` expert episodes
  (sampled actions, as ``expert``, from another random stream, so disjoint from the
  demonstrations) followed by ``MIX_RANDOM_PER_EXPERT * size`` uniform-random episodes.

Same arguments -> identical arrays under any BLAS kernels and thread counts (numpy Generators
seeded from ``seed``; executed actions rounded to ``ACTION_GRID`` so that the last-bit rounding
of the policies' float64 products cannot reach the simulator). Datasets built before
the grid (file names without ``_g2``; ``GENERATOR_VERSION``) differed across CPUs whose BLAS
kernels differ (``built_on`` in the sidecar names the CPU and kernels; experiments/README.md).
"""

from __future__ import annotations

import os
import time

import numpy as np

from mboil_jax.data.schema import Dataset, concat, load_dataset, save_dataset
from mboil_jax.expert.policies import load_manifest, load_policy_file

DEFAULT_SIZES = {"expert": 50, "expert_det": 50, "w": 1_000_000, "n": 1_000_000, "mix": 200}
MIX_RANDOM_PER_EXPERT = 10
"""``mix``: random episodes per expert episode (DWBC's DemoDICE setting: 200 expert + 2000
random trajectories, ``main_setting_demodice.py``)"""
KINDS = tuple(DEFAULT_SIZES)
BLAS_THREADS = {1: 2, 2: 1}
"""BLAS threads for the policies' forward passes while a dataset is built, per generator, so a
build's bits and speed do not depend on the process's thread settings. Generator 1's arrays
depend on it (OpenBLAS splits a product over its threads above a size, the rounding changes,
and MuJoCo's chaos carried a last-bit difference in one action into other episodes: walker2d
``expert``, 50 episodes, sha256 098ff2fd... on 2 threads, ef9ffb30... on 1), so it keeps the 2
its recorded datasets were built with. Generator 2's grid makes the bits independent of it,
and one thread leaves the cores to the MuJoCo stepping threads (``CpuVecEnv``): walker2d ``w``
(1M) 94.7 s on 2 threads, 58.9 s on 1, the same bits (2-core CPU, ``benchmarks/data_build.py``)."""
GENERATOR_VERSION = 2
"""2: executed actions on ``ACTION_GRID`` (2026-12-21), file names end in ``_g2``; 1 (no
suffix): actions as the policies' float64 products gave them, bits that depend on the BLAS
kernels. ``generator=1`` rebuilds the datasets of the cells recorded before version 2: on a CPU
with AVX-512 under ``OPENBLAS_CORETYPE=SkylakeX`` (the kernels the H200 hosts' OpenBLAS picked)
the 2-core CPU rebuilt their hopper / walker2d / halfcheetah expert_det bit for bit (903477cb...,
8f1fba5b..., 3983a6e8...)."""
GENERATORS = (1, 2)
FILE_STEMS = {"expert": "expert-sampled", "expert_det": "expert_det", "w": "w", "n": "n", "mix": "mix"}
"""the kind's part of a cached file name (sampled expert data has its own name, so a file
built when ``expert`` meant deterministic demonstrations is never read as sampled ones)"""


def default_data_dir() -> str:
    from mboil_jax.util.io import cache_root

    return os.path.join(cache_root(), "datasets")


ACTION_GRID = 2.0 ** -16
"""Executed actions are rounded to multiples of this before they step the simulator (and are
stored so, exactly, in float32). The policies' float64 products round differently under other
BLAS kernels (AVX-512 or AVX2 hosts, OpenBLAS core types, thread counts) by a few units in the
last place (an action's error ~1e-15); MuJoCo's chaos would carry that into other episodes.
Against a grid of 1.5e-5 such an error moves an action across a rounding boundary with
probability ~1e-10, about once in a thousand 1M-transition datasets (measured: the same arrays
under OpenBLAS's Haswell, Sandybridge, Prescott and SkylakeX kernels, 1 and 2 threads;
tests/test_data.py). The grid is far below the policies' action noise (std 0.1-0.75)."""


def on_action_grid(a) -> np.ndarray:
    """``a`` [B, act] clipped to [-1, 1] and rounded to the nearest multiple of ``ACTION_GRID``."""
    return np.round(np.clip(np.asarray(a, np.float64), -1.0, 1.0) / ACTION_GRID) * ACTION_GRID


def collect(env_name: str, act_fn, size: int | None, rng: np.random.Generator, num_envs: int = 256,
            episodes: int | None = None, progress=None, grid: bool = True) -> Dataset:
    """Runs ``num_envs`` copies with ``act_fn(obs [B, d], rng) -> [B, a]``, its actions clipped
    to [-1, 1] and (``grid``, generator 2) rounded to ``ACTION_GRID``.

    Stops after ``size`` transitions (whole rows, the last partial episodes marked as
    timeouts) or, with ``episodes``, after that many complete episodes (one per copy,
    ``num_envs`` must equal ``episodes``). Episodes are stored contiguously in order of
    their start.
    """
    from mboil_jax.envs import make_cpu
    from mboil_jax.envs.episodes import run_episodes

    env = make_cpu(env_name, num_envs=num_envs)
    obs = env.reset(rng)
    now = {"qpos": env.qpos.copy(), "qvel": env.qvel.copy(), "ep": np.arange(num_envs), "next_id": num_envs}
    rows = {k: [] for k in ("obs", "act", "next", "rew", "term", "trunc", "ep", "qpos", "qvel", "keep")}

    def record(t, o, act, res, alive):
        for k, v in (("obs", o), ("act", act), ("next", res.obs), ("rew", res.reward), ("term", res.terminated),
                     ("trunc", res.truncated), ("ep", now["ep"]), ("qpos", now["qpos"]), ("qvel", now["qvel"]),
                     ("keep", alive)):
            rows[k].append(np.array(v, copy=True))
        if progress is not None:
            progress.update(int(alive.sum()))
        now["qpos"], now["qvel"] = env.qpos.copy(), env.qvel.copy()  # the states the next step starts from

    def reset_done(done, next_obs):
        o = env.reset_where(done, rng)
        now["qpos"], now["qvel"] = env.qpos.copy(), env.qvel.copy()
        now["ep"] = now["ep"].copy()
        now["ep"][done] = now["next_id"] + np.arange(int(done.sum()))
        now["next_id"] += int(done.sum())
        return o

    try:
        step_action = on_action_grid if grid else (lambda a: np.clip(a, -1.0, 1.0))
        run_episodes(env, lambda o, t: step_action(act_fn(o, rng)), obs, on_step=record,
                     max_steps=None if episodes else int(np.ceil(size / num_envs)),
                     reset_done=None if episodes else reset_done)
    finally:
        env.close()
    stack = {k: np.stack(v, 1).reshape((-1,) + np.asarray(v[0]).shape[1:]) for k, v in rows.items()}  # [B*T, ...] env-major
    keep = stack.pop("keep")
    stack = {k: v[keep] for k, v in stack.items()}
    order = np.argsort(stack["ep"], kind="stable")  # env-major + time order within an episode
    stack = {k: v[order] for k, v in stack.items()}
    if size is not None:
        stack = {k: v[:size] for k, v in stack.items()}
    ep = stack["ep"]
    _, ep = np.unique(ep, return_inverse=True)
    last = np.ones(len(ep), bool)
    last[:-1] = ep[1:] != ep[:-1]
    timeouts = (stack["trunc"] | (last & ~stack["term"])).astype(bool)
    return Dataset(observations=stack["obs"].astype(np.float32), actions=stack["act"].astype(np.float32),
                   next_observations=stack["next"].astype(np.float32), rewards=stack["rew"].astype(np.float32),
                   terminals=stack["term"].astype(bool), timeouts=timeouts, episode=ep.astype(np.int32),
                   qpos=stack["qpos"], qvel=stack["qvel"])


def episode_returns(ds: Dataset) -> np.ndarray:
    """Returns of the episodes that end in a terminal or a 1000-step timeout."""
    rets = np.bincount(ds.episode, weights=ds.rewards)
    lengths = np.bincount(ds.episode)
    last = np.flatnonzero(np.r_[ds.episode[1:] != ds.episode[:-1], True])
    complete = ds.terminals[last] | (lengths >= 1000)
    return rets[complete]


def _stats(ds: Dataset) -> dict:
    r = episode_returns(ds)
    if len(r) == 0:
        return {"episodes_complete": 0}
    hist, edges = np.histogram(r, bins=10)
    return {"episodes_complete": int(len(r)), "return_mean": float(r.mean()), "return_std": float(r.std()),
            "return_min": float(r.min()), "return_max": float(r.max()),
            "return_histogram": {"counts": hist.tolist(), "edges": [float(e) for e in edges]}}


def build_host() -> dict:
    """The CPU a dataset is built on and the BLAS kernels of its policies' products, e.g.
    ``{"cpu": "AMD EPYC", "avx512": False, "blas": ["openblas Haswell"]}``: datasets built
    with other kernels differ in their last bits."""
    import platform

    from threadpoolctl import threadpool_info

    cpu, flags = platform.processor() or platform.machine(), ""
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
        cpu = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")), cpu)
        flags = next((ln for ln in info.splitlines() if ln.startswith("flags")), "")
    except OSError:
        pass
    return {"cpu": cpu, "avx512": " avx512f" in flags,
            "blas": sorted({f"{i.get('internal_api')} {i.get('architecture')}" for i in threadpool_info()
                            if i.get("user_api") == "blas"})}


def generate(env: str, kind: str, size: int | None = None, seed: int = 0, progress: bool = True,
             policy_root: str | None = None, generator: int = GENERATOR_VERSION) -> Dataset:
    """Builds the dataset ``kind`` in memory (see the module docstring) with ``generator``
    (``GENERATORS``); its meta's ``built_on`` is ``build_host()``."""
    from threadpoolctl import threadpool_limits

    if generator not in GENERATORS:
        raise ValueError(f"--generator must be one of {list(GENERATORS)}, got {generator}")
    with threadpool_limits(limits=BLAS_THREADS[generator], user_api="blas"):
        ds = _generate(env, kind, size, seed, progress, policy_root, generator)
        ds.meta["built_on"] = build_host()
        return ds


def _generate(env: str, kind: str, size: int | None, seed: int, progress: bool, policy_root: str | None,
              generator: int) -> Dataset:
    from functools import partial

    from tqdm import tqdm

    collect_ = partial(collect, grid=generator >= 2)

    if kind not in KINDS:
        raise ValueError(f"unknown dataset kind {kind!r}: expected one of {list(KINDS)}")
    size = DEFAULT_SIZES[kind] if size is None else size
    if size < 1:
        raise ValueError(f"--size must be >= 1, got {size}")
    rng = np.random.default_rng([seed, {"expert_det": 1, "w": 2, "n": 3, "expert": 4, "mix": 5}[kind]])
    meta = {"env": env, "kind": kind, "seed": seed, "generator": generator,
            "action_grid": ACTION_GRID if generator >= 2 else None}
    if kind in ("expert", "expert_det"):
        sampled = kind == "expert"
        man = load_manifest(env, policy_root)
        pol = load_policy_file(env, man["expert"]["file"], policy_root)
        bar = tqdm(total=size * 1000, desc=f"{env} {kind}", disable=not progress, mininterval=2)
        ds = collect_(env, lambda o, r: pol.act(o, r, deterministic=not sampled), None, rng, num_envs=size,
                     episodes=size, progress=bar)
        bar.close()
        meta.update(sources=[{"file": man["expert"]["file"], "mode": "sampled" if sampled else "deterministic"}],
                    episodes=size, action_noise=action_noise(pol, ds), **_stats(ds))
    elif kind == "mix":
        man = load_manifest(env, policy_root)
        pol = load_policy_file(env, man["expert"]["file"], policy_root)
        n_rand = MIX_RANDOM_PER_EXPERT * size
        bar = tqdm(total=size * 1000 + n_rand * 30, desc=f"{env} mix", disable=not progress, mininterval=2)
        exp = collect_(env, lambda o, r: pol.act(o, r, deterministic=False), None, rng, num_envs=size,
                      episodes=size, progress=bar)
        rand = collect_(env, lambda o, r: r.uniform(-1, 1, size=(len(o), _act_size(env))), None, rng,
                       num_envs=n_rand, episodes=n_rand, progress=bar)
        bar.close()
        ds = concat([exp, rand])
        meta.update(sources=[{"file": man["expert"]["file"], "mode": "sampled", "episodes": size,
                              "transitions": len(exp)},
                             {"policy": "uniform random actions", "episodes": n_rand, "transitions": len(rand)}],
                    **_stats(ds))
    elif kind == "n":
        bar = tqdm(total=size, desc=f"{env} random", disable=not progress, mininterval=2)
        ds = collect_(env, lambda o, r: r.uniform(-1, 1, size=(len(o), _act_size(env))), size, rng,
                     num_envs=_num_envs(size), progress=bar)
        bar.close()
        meta.update(sources=[{"policy": "uniform random actions"}], **_stats(ds))
    elif kind == "w":
        man = load_manifest(env, policy_root)
        curve = man["learning_curve"]
        if len(curve) < 1:
            raise ValueError(f"the shipped manifest for {env} has no learning-curve policies")
        shares = np.full(len(curve), size // len(curve))
        shares[: size - shares.sum()] += 1
        parts, sources = [], []
        bar = tqdm(total=size, desc=f"{env} w", disable=not progress, mininterval=2)
        for entry, share in zip(curve, shares):
            pol = load_policy_file(env, entry["file"], policy_root)
            part = collect_(env, lambda o, r, p=pol: p.act(o, r, deterministic=False), int(share), rng,
                           num_envs=_num_envs(int(share)), progress=bar)
            parts.append(part)
            st = _stats(part)
            sources.append({"file": entry["file"], "env_steps": entry["env_steps"], "transitions": int(share),
                            "mode": "stochastic", **{k: st.get(k) for k in ("episodes_complete", "return_mean", "return_std")}})
        bar.close()
        ds = concat(parts)
        meta.update(sources=sources, **_stats(ds))
    ds.meta = meta
    return ds


def action_noise(pol, ds: Dataset) -> dict:
    """How far the stored actions are from the policy's deterministic ones: the policy's
    pre-squash std per action dimension (mean over the dataset's states) and the std of
    ``action - tanh(mean)`` per dimension (0 for deterministic data)."""
    mean, log_std = pol.mean_logstd(ds.observations)
    dev = ds.actions - np.tanh(mean)
    return {"policy_std": np.exp(log_std).mean(0).round(4).tolist(),
            "executed_minus_deterministic_std": dev.std(0).round(4).tolist()}


def _num_envs(size: int) -> int:
    """Parallel copies so each runs >= 2 full-length episodes: the data cut at its end
    must not bias the state distribution towards early-episode states."""
    return int(max(1, min(256, size // 2000)))


def _act_size(env: str) -> int:
    from mboil_jax.data.schema import env_dims

    return env_dims(env)[1]


def _policies_tag(env: str) -> str:
    """Short checksum of the shipped manifest: datasets built from other policies get
    another file name, so a cached dataset is never silently reused across policy updates."""
    import hashlib

    from mboil_jax.expert.policies import policy_dir

    path = os.path.join(policy_dir(env), "manifest.json")
    if not os.path.exists(path):
        return "nopolicies"
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()[:10]


def dataset_path(env: str, kind: str, size: int | None, seed: int, data_dir: str | None = None,
                 generator: int = GENERATOR_VERSION) -> str:
    """The cache file of a dataset; generator 1's files keep their names from before version 2."""
    if kind not in KINDS:
        raise ValueError(f"unknown dataset kind {kind!r}: expected one of {list(KINDS)}")
    size = DEFAULT_SIZES[kind] if size is None else size
    tag = ("" if kind == "n" else "_" + _policies_tag(env)) + (f"_g{generator}" if generator >= 2 else "")
    return os.path.join(data_dir or default_data_dir(), f"{env}_{FILE_STEMS[kind]}_{size}_seed{seed}{tag}.npz")


def ensure_dataset(env: str, kind: str, size: int | None = None, seed: int = 0, data_dir: str | None = None,
                   progress: bool = True, generator: int = GENERATOR_VERSION) -> tuple[Dataset, str]:
    """Loads the cached dataset, building (and caching) it on first use."""
    path = dataset_path(env, kind, size, seed, data_dir, generator)
    if os.path.exists(path):
        return load_dataset(path, env=env, kind=kind), path
    t = time.time()
    ds = generate(env, kind, size, seed, progress=progress, generator=generator)
    ds.meta["build_wall_s"] = round(time.time() - t, 1)
    save_dataset(path, ds)
    return load_dataset(path, env=env, kind=kind), path
