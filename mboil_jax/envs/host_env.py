"""C MuJoCo (float64) behind ``jax.pure_callback``: Gymnasium's simulator inside a jitted function.

``HostMujocoEnv`` has ``MjxEnv``'s interface (``reset``, ``reset_to``, ``step`` on one copy,
``jax.vmap`` for batches, Brax ``State``), so the Adversarial-IL rollouts
(``method.rollout``) run on it unchanged. Each vmapped ``step`` is one host call that steps
every copy of the batch (lanes x rollouts) with ``mj_step`` on a thread pool, as
``CpuVecEnv`` does. The simulator state travels through the jitted computation as the float64
bit patterns of ``qpos``, ``qvel`` and ``qacc_warmstart`` (uint32 pairs: JAX runs in float32),
so nothing is rounded between steps and a trajectory is bit-identical to ``CpuVecEnv``'s and
hence Gymnasium's (``tests/test_host_env.py``).

Why: on a CPU, MJX is the slow path (a vmapped float32 solver that pays every line-search
iteration; Adversarial IL's epoch at 5000 rollouts took 133 s for three seeds on the 2-core
CPU) while C MuJoCo steps hopper at about 23,000 env steps/s there
(``benchmarks/true_env_sim.py`` measures both). It is also the simulator the policies are
evaluated in; MJX's float32 trajectories drift from it.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from flax import struct

from mboil_jax.envs import tasks
from mboil_jax.envs.cpu_env import MIN_ENVS_PER_THREAD


@struct.dataclass
class HostPhysics:
    """One copy's simulator state as float64 bit patterns: ``qpos [nq, 2]``, ``qvel [nv, 2]``,
    ``warmstart [nv, 2]`` (uint32 pairs; ``to_bits`` / ``from_bits``)."""

    qpos: jax.Array
    qvel: jax.Array
    warmstart: jax.Array


def to_bits(x: np.ndarray) -> np.ndarray:
    """float64 ``[..., n]`` -> its bit pattern as uint32 ``[..., n, 2]`` (lossless)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    return x.view(np.uint32).reshape(x.shape + (2,))


def from_bits(b: np.ndarray) -> np.ndarray:
    """uint32 ``[..., n, 2]`` -> float64 ``[..., n]`` (inverse of ``to_bits``)."""
    b = np.ascontiguousarray(b, dtype=np.uint32)
    return b.reshape(b.shape[:-2] + (b.shape[-2] * 2,)).view(np.float64)


class HostMujocoEnv:
    """A Gymnasium v5 task in C MuJoCo (float64, the MJCF unchanged), callable from jitted code.

    ``reset(key)``, ``reset_to(qpos, qvel)`` and ``step(state, action)`` act on one copy (vmap
    them); ``State.obs``, ``reward``, ``done`` and ``info`` are float32 as ``MjxEnv``'s, and
    ``pipeline_state`` is a ``HostPhysics``.
    """

    backend = "mujoco"

    def __init__(self, name: str, num_threads: int | None = None):
        self.spec = tasks.get_task(name)
        self.name = name
        self.mj_model = mujoco.MjModel.from_xml_path(self.spec.xml_path)
        d = mujoco.MjData(self.mj_model)
        self.nq, self.nv, self.nu = self.mj_model.nq, self.mj_model.nv, self.mj_model.nu
        self.observation_size, self.action_size = self.nq - 1 + self.nv, self.nu
        self._init_qpos = np.asarray(d.qpos, np.float32)
        self._init_qvel = np.asarray(d.qvel, np.float32)
        self.dt = float(self.mj_model.opt.timestep * self.spec.frame_skip)
        self.num_threads = max(1, num_threads or min(os.cpu_count() or 1, 16))
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        # one MjData per chunk, owned here: the callback runs on XLA's worker threads, whose
        # Python thread state is torn down after each call (thread-local MjData segfaults there)
        self._datas = [mujoco.MjData(self.mj_model) for _ in range(self.num_threads)]
        self._lock = threading.Lock()  # one host step at a time: chunks own self._datas

    # ------------------------------------------------------------ host side
    def _parallel(self, fn, n: int) -> None:
        """``fn(data, lo, hi)`` over ``threads`` chunks of ``range(n)``, chunk j on ``self._datas[j]``."""
        threads = min(self.num_threads, max(1, n // MIN_ENVS_PER_THREAD))
        with self._lock:
            if threads == 1 or self._pool is None:
                fn(self._datas[0], 0, n)
                return
            edges = np.linspace(0, n, threads + 1).astype(int)
            jobs = [self._pool.submit(fn, self._datas[j], lo, hi) for j, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))]
            for f in jobs:
                f.result()

    def _host_reset(self, qpos, qvel):
        """float32 ``qpos [..., nq]``, ``qvel [..., nv]`` -> bits, obs, as Gymnasium's ``reset``
        (``mj_resetData``, set the state, ``mj_forward``: the warm start is zero)."""
        lead = qpos.shape[:-1]
        q = np.asarray(qpos, np.float64).reshape(-1, self.nq)
        v = np.asarray(qvel, np.float64).reshape(-1, self.nv)
        w = np.zeros_like(v)
        obs = tasks.observation(self.spec, q, v).astype(np.float32)
        return (to_bits(q).reshape(lead + (self.nq, 2)), to_bits(v).reshape(lead + (self.nv, 2)),
                to_bits(w).reshape(lead + (self.nv, 2)), obs.reshape(lead + (-1,)))

    def _host_step(self, qpos_b, qvel_b, warm_b, action):
        """One env step (``frame_skip`` x ``mj_step``) of every copy; shapes as ``HostPhysics``
        with any leading batch dims, ``action [..., nu]``."""
        lead = action.shape[:-1]
        qpos = from_bits(qpos_b).reshape(-1, self.nq).copy()
        qvel = from_bits(qvel_b).reshape(-1, self.nv).copy()
        warm = from_bits(warm_b).reshape(-1, self.nv).copy()
        act = np.asarray(action, np.float64).reshape(-1, self.nu)
        if not np.all(np.isfinite(act)):
            raise ValueError("HostMujocoEnv.step: actions contain NaN or Inf")
        x_before = qpos[:, 0].copy()
        m, fs = self.mj_model, self.spec.frame_skip

        def work(d, lo, hi):
            for i in range(lo, hi):
                d.qpos[:] = qpos[i]
                d.qvel[:] = qvel[i]
                d.qacc_warmstart[:] = warm[i]
                d.ctrl[:] = act[i]
                mujoco.mj_step(m, d, fs)
                qpos[i] = d.qpos
                qvel[i] = d.qvel
                warm[i] = d.qacc_warmstart

        self._parallel(work, act.shape[0])
        healthy = tasks.is_healthy(self.spec, qpos, qvel)
        rew = tasks.reward(self.spec, x_before, qpos[:, 0], act, healthy, self.dt)
        xvel = (qpos[:, 0] - x_before) / self.dt
        obs = tasks.observation(self.spec, qpos, qvel).astype(np.float32)
        shape = lambda x, tail=(): np.asarray(x).reshape(lead + tail)  # noqa: E731
        return (to_bits(qpos).reshape(lead + (self.nq, 2)), to_bits(qvel).reshape(lead + (self.nv, 2)),
                to_bits(warm).reshape(lead + (self.nv, 2)), obs.reshape(lead + (-1,)),
                shape(rew.astype(np.float32)), shape(np.asarray(healthy, bool)), shape(xvel.astype(np.float32)))

    # ------------------------------------------------------------ jittable interface
    def reset(self, rng: jax.Array) -> State:
        dq, dv = tasks.reset_noise_jax(self.spec, rng, self.nq, self.nv)
        return self.reset_to(self._init_qpos + dq, self._init_qvel + dv)

    def reset_to(self, qpos: jax.Array, qvel: jax.Array) -> State:
        """State at ``qpos [nq]``, ``qvel [nv]`` (vmap for batches), as Gymnasium's reset."""
        qpos = jnp.asarray(qpos, jnp.float32)
        qvel = jnp.asarray(qvel, jnp.float32)
        out = (jax.ShapeDtypeStruct((self.nq, 2), jnp.uint32), jax.ShapeDtypeStruct((self.nv, 2), jnp.uint32),
               jax.ShapeDtypeStruct((self.nv, 2), jnp.uint32),
               jax.ShapeDtypeStruct((self.observation_size,), jnp.float32))
        qb, vb, wb, obs = jax.pure_callback(self._host_reset, out, qpos, qvel, vmap_method="broadcast_all")
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=HostPhysics(qb, vb, wb), obs=obs, reward=zero, done=zero,
                     metrics={"x_velocity": zero}, info={"steps": zero, "truncation": zero})

    def step(self, state: State, action: jax.Array) -> State:
        ps = state.pipeline_state
        out = (jax.ShapeDtypeStruct((self.nq, 2), jnp.uint32), jax.ShapeDtypeStruct((self.nv, 2), jnp.uint32),
               jax.ShapeDtypeStruct((self.nv, 2), jnp.uint32),
               jax.ShapeDtypeStruct((self.observation_size,), jnp.float32),
               jax.ShapeDtypeStruct((), jnp.float32), jax.ShapeDtypeStruct((), jnp.bool_),
               jax.ShapeDtypeStruct((), jnp.float32))
        qb, vb, wb, obs, rew, healthy, xvel = jax.pure_callback(
            self._host_step, out, ps.qpos, ps.qvel, ps.warmstart, jnp.asarray(action, jnp.float32),
            vmap_method="broadcast_all")
        steps = state.info["steps"] + 1.0
        done, truncation = tasks.episode_flags(self.spec, healthy, steps, jnp.float32, jnp)
        return state.replace(pipeline_state=HostPhysics(qb, vb, wb), obs=obs, reward=rew, done=done,
                             metrics=dict(state.metrics, x_velocity=xvel),
                             info=dict(state.info, steps=steps, truncation=truncation))
