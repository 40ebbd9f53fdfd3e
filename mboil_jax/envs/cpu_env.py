"""C-MuJoCo (float64) vectorised environment: the fast path on CPU.

Each of the ``num_envs`` copies owns an ``MjData`` and is stepped exactly as
Gymnasium's ``MujocoEnv`` steps it (``mj_step`` x frame_skip, then
``mj_rnePostConstraint``), so trajectories are bit-identical to Gymnasium's. Batches
are split over a thread pool: ``mj_step`` releases the GIL.
"""

from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from mboil_jax.envs import tasks


@dataclasses.dataclass
class StepResult:
    """One vectorised step. Shapes: obs ``[B, obs_dim]``, the rest ``[B]``."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    x_velocity: np.ndarray


MIN_ENVS_PER_THREAD = 8
"""copies stepped per thread at least (a walker2d step is ~80 us, a thread's task ~30 us to
hand over; each copy is stepped alone, so the split changes no result). 32 before 2026-12-21:
a 1M ``w`` build's 33-35 copies per policy then stepped on one thread."""


def _default_threads() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


class CpuVecEnv:
    """``num_envs`` copies of a task in C MuJoCo.

    ``reset``/``reset_to`` set every copy; ``step`` advances every copy (no auto-reset:
    call ``reset_to`` or ``reset_where`` on finished copies). Episode step counts are
    tracked so ``truncated`` flags Gymnasium's 1000-step TimeLimit.
    """

    def __init__(self, name: str, num_envs: int = 1, num_threads: int | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.spec = tasks.get_task(name)
        self.model = mujoco.MjModel.from_xml_path(self.spec.xml_path)
        self.num_envs = num_envs
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.init_qpos = self.datas[0].qpos.copy()
        self.init_qvel = self.datas[0].qvel.copy()
        self.dt = float(self.model.opt.timestep * self.spec.frame_skip)
        self.nq, self.nv, self.nu = self.model.nq, self.model.nv, self.model.nu
        self.observation_size = self.nq - 1 + self.nv
        self.action_size = self.nu
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.qpos = np.zeros((num_envs, self.nq))
        self.qvel = np.zeros((num_envs, self.nv))
        threads = num_threads or _default_threads()
        self._threads = max(1, min(threads, num_envs // MIN_ENVS_PER_THREAD))
        self._pool = ThreadPoolExecutor(self._threads) if self._threads > 1 else None

    # ------------------------------------------------------------------ helpers
    def _chunks(self):
        edges = np.linspace(0, self.num_envs, self._threads + 1).astype(int)
        return list(zip(edges[:-1], edges[1:]))

    def _parallel(self, fn):
        if self._pool is None:
            fn(0, self.num_envs)
        else:
            for f in [self._pool.submit(fn, lo, hi) for lo, hi in self._chunks()]:
                f.result()

    def observation(self) -> np.ndarray:
        return tasks.observation(self.spec, self.qpos, self.qvel)

    # ------------------------------------------------------------------ API
    def sample_initial_state(self, rng: np.random.Generator, n: int | None = None):
        """Gymnasium's reset distribution: ``(qpos [n, nq], qvel [n, nv])``."""
        n = self.num_envs if n is None else n
        u = rng.uniform(-1.0, 1.0, size=(n, self.nq))
        z = rng.uniform(-1.0, 1.0, size=(n, self.nv)) if self.spec.qvel_noise == "uniform" else rng.standard_normal((n, self.nv))
        dq, dv = tasks.reset_noise(self.spec, u, z)
        return self.init_qpos + dq, self.init_qvel + dv

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Resets every copy from Gymnasium's initial distribution; returns obs ``[B, obs_dim]``."""
        qpos, qvel = self.sample_initial_state(rng)
        return self.reset_to(qpos, qvel)

    def reset_to(self, qpos, qvel, mask=None) -> np.ndarray:
        """Sets copies to ``qpos [B, nq]``, ``qvel [B, nv]`` (where ``mask [B]``) as Gymnasium's
        ``reset`` does (``mj_resetData``, set state, ``mj_forward``); returns obs ``[B, obs_dim]``."""
        qpos = np.asarray(qpos, dtype=np.float64).reshape(self.num_envs, self.nq)
        qvel = np.asarray(qvel, dtype=np.float64).reshape(self.num_envs, self.nv)
        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        m = self.model
        for i in idx:
            d = self.datas[i]
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos[i]
            d.qvel[:] = qvel[i]
            mujoco.mj_forward(m, d)
            self.qpos[i] = d.qpos
            self.qvel[i] = d.qvel
        self.steps[idx] = 0
        return self.observation()

    def reset_where(self, mask, rng: np.random.Generator) -> np.ndarray:
        """Resets the copies selected by ``mask [B]`` from the initial distribution."""
        qpos, qvel = self.sample_initial_state(rng)
        return self.reset_to(qpos, qvel, mask=mask)

    def step(self, actions) -> StepResult:
        """Applies ``actions [B, act_dim]`` for ``frame_skip`` physics steps to every copy."""
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.nu)
        if not np.all(np.isfinite(actions)):
            raise ValueError("CpuVecEnv.step: actions contain NaN or Inf")
        x_before = self.qpos[:, 0].copy()
        m, fs = self.model, self.spec.frame_skip
        qpos, qvel, datas = self.qpos, self.qvel, self.datas

        def work(lo, hi):
            for i in range(lo, hi):
                d = datas[i]
                d.ctrl[:] = actions[i]
                mujoco.mj_step(m, d, fs)
                mujoco.mj_rnePostConstraint(m, d)
                qpos[i] = d.qpos
                qvel[i] = d.qvel

        self._parallel(work)
        self.steps += 1
        healthy = tasks.is_healthy(self.spec, qpos, qvel)
        rew = tasks.reward(self.spec, x_before, qpos[:, 0], actions, healthy, self.dt)
        terminated = np.logical_not(healthy) if self.spec.terminate_when_unhealthy else np.zeros(self.num_envs, bool)
        truncated = np.logical_and(self.steps >= self.spec.max_episode_steps, np.logical_not(terminated))
        return StepResult(
            obs=self.observation(),
            reward=rew,
            terminated=terminated,
            truncated=truncated,
            x_velocity=(qpos[:, 0] - x_before) / self.dt,
        )

    def close(self):
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
