"""Task definitions: Gymnasium v5 Hopper, HalfCheetah and Walker2d, written once.

Every function here takes an array module ``xp`` (``numpy`` or ``jax.numpy``) so the
C-MuJoCo path (float64, numpy) and the MJX path (float32, jax) share one definition
of the observation, reward, health and termination rules. Values are copied from
``gymnasium/envs/mujoco/{hopper,walker2d,half_cheetah}_v5.py`` (gymnasium 1.4.0).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One Gymnasium v5 locomotion task.

    Attributes:
      name: our short name (``hopper`` ...).
      gym_id: the Gymnasium id it reproduces.
      xml_file: MJCF file name inside ``gymnasium/envs/mujoco/assets``.
      frame_skip: physics steps per env step.
      forward_reward_weight, ctrl_cost_weight, healthy_reward: reward weights.
      terminate_when_unhealthy: whether an unhealthy state ends the episode.
      healthy_z_range, healthy_angle_range: open intervals for qpos[1], qpos[2];
        ``None`` where the task has no such rule.
      healthy_state_range: open interval for ``concat(qpos[2:], qvel)`` (Hopper only).
      reset_noise_scale: half-width of the uniform qpos noise at reset.
      qvel_noise: ``"uniform"`` (same half-width) or ``"normal"`` (std = scale).
      velocity_clip: observation clips qvel to +-this; ``None`` for no clip.
      and the episode's step limit (Gymnasium's TimeLimit), the last field.
    """

    name: str
    gym_id: str
    xml_file: str
    frame_skip: int
    forward_reward_weight: float
    ctrl_cost_weight: float
    healthy_reward: float
    terminate_when_unhealthy: bool
    healthy_z_range: tuple[float, float] | None
    healthy_angle_range: tuple[float, float] | None
    healthy_state_range: tuple[float, float] | None
    reset_noise_scale: float
    qvel_noise: str
    velocity_clip: float | None
    max_episode_steps: int = 1000

    @property
    def xml_path(self) -> str:
        import gymnasium

        return os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", self.xml_file)


TASKS: dict[str, TaskSpec] = {
    "hopper": TaskSpec(
        name="hopper",
        gym_id="Hopper-v5",
        xml_file="hopper.xml",
        frame_skip=4,
        forward_reward_weight=1.0,
        ctrl_cost_weight=1e-3,
        healthy_reward=1.0,
        terminate_when_unhealthy=True,
        healthy_z_range=(0.7, math.inf),
        healthy_angle_range=(-0.2, 0.2),
        healthy_state_range=(-100.0, 100.0),
        reset_noise_scale=5e-3,
        qvel_noise="uniform",
        velocity_clip=10.0,
    ),
    "walker2d": TaskSpec(
        name="walker2d",
        gym_id="Walker2d-v5",
        xml_file="walker2d_v5.xml",
        frame_skip=4,
        forward_reward_weight=1.0,
        ctrl_cost_weight=1e-3,
        healthy_reward=1.0,
        terminate_when_unhealthy=True,
        healthy_z_range=(0.8, 2.0),
        healthy_angle_range=(-1.0, 1.0),
        healthy_state_range=None,
        reset_noise_scale=5e-3,
        qvel_noise="uniform",
        velocity_clip=10.0,
    ),
    "halfcheetah": TaskSpec(
        name="halfcheetah",
        gym_id="HalfCheetah-v5",
        xml_file="half_cheetah.xml",
        frame_skip=5,
        forward_reward_weight=1.0,
        ctrl_cost_weight=0.1,
        healthy_reward=0.0,
        terminate_when_unhealthy=False,
        healthy_z_range=None,
        healthy_angle_range=None,
        healthy_state_range=None,
        reset_noise_scale=0.1,
        qvel_noise="normal",
        velocity_clip=None,
    ),
}


def get_task(name: str) -> TaskSpec:
    """Returns the TaskSpec for ``name``; raises ValueError naming the valid tasks."""
    if name not in TASKS:
        raise ValueError(f"unknown env {name!r}: expected one of {sorted(TASKS)}")
    return TASKS[name]


def _open_interval(xp: Any, x, bounds):
    lo, hi = bounds
    return xp.logical_and(lo < x, x < hi)


def observation(spec: TaskSpec, qpos, qvel, xp: Any = np):
    """Observation ``concat(qpos[1:], clip(qvel))``; works on ``[..., nq]``, ``[..., nv]``."""
    if spec.velocity_clip is not None:
        qvel = xp.clip(qvel, -spec.velocity_clip, spec.velocity_clip)
    return xp.concatenate([qpos[..., 1:], qvel], axis=-1)


def is_healthy(spec: TaskSpec, qpos, qvel, xp: Any = np):
    """Gymnasium's ``is_healthy`` on the true state; ``[...]`` bool."""
    healthy = xp.ones(qpos.shape[:-1], dtype=bool)
    if spec.healthy_z_range is not None:
        healthy = xp.logical_and(healthy, _open_interval(xp, qpos[..., 1], spec.healthy_z_range))
    if spec.healthy_angle_range is not None:
        healthy = xp.logical_and(healthy, _open_interval(xp, qpos[..., 2], spec.healthy_angle_range))
    if spec.healthy_state_range is not None:
        state = xp.concatenate([qpos[..., 2:], qvel], axis=-1)
        healthy = xp.logical_and(healthy, xp.all(_open_interval(xp, state, spec.healthy_state_range), axis=-1))
    return healthy


def is_healthy_obs(spec: TaskSpec, obs, xp: Any = np):
    """``is_healthy`` computed from observations alone (for model rollouts); ``[...]`` bool.

    Observations hold ``qpos[1:]`` and the *clipped* velocities, so Hopper's state-range
    rule sees velocities clipped to +-10: it can never fire on a velocity (the true rule
    fires only beyond +-100), and is exact for the position part. z and angle are exact.
    """
    healthy = xp.ones(obs.shape[:-1], dtype=bool)
    if spec.healthy_z_range is not None:
        healthy = xp.logical_and(healthy, _open_interval(xp, obs[..., 0], spec.healthy_z_range))
    if spec.healthy_angle_range is not None:
        healthy = xp.logical_and(healthy, _open_interval(xp, obs[..., 1], spec.healthy_angle_range))
    if spec.healthy_state_range is not None:
        healthy = xp.logical_and(healthy, xp.all(_open_interval(xp, obs[..., 1:], spec.healthy_state_range), axis=-1))
    return healthy


def termination_obs(spec: TaskSpec, obs, xp: Any = np):
    """Termination of (possibly predicted) observations ``[..., obs_dim]`` -> ``[...]`` bool."""
    if not spec.terminate_when_unhealthy:
        return xp.zeros(obs.shape[:-1], dtype=bool)
    return xp.logical_not(is_healthy_obs(spec, obs, xp))


def reward(spec: TaskSpec, x_before, x_after, action, healthy, dt: float, xp: Any = np):
    """Gymnasium v5 reward: forward velocity + healthy bonus - control cost; ``[...]``."""
    forward = spec.forward_reward_weight * (x_after - x_before) / dt
    ctrl = spec.ctrl_cost_weight * xp.sum(xp.square(action), axis=-1)
    survive = spec.healthy_reward * healthy.astype(forward.dtype) if spec.healthy_reward else 0.0
    return forward + survive - ctrl


def reset_noise(spec: TaskSpec, u_qpos, z_qvel):
    """Maps unit noise to Gymnasium's reset noise.

    Args:
      u_qpos: uniform(-1, 1) samples ``[..., nq]``.
      z_qvel: uniform(-1, 1) samples (``qvel_noise == "uniform"``) or standard normal
        samples (``"normal"``) ``[..., nv]``.
    Returns:
      (qpos_noise, qvel_noise) to add to the model's initial qpos/qvel.
    """
    s = spec.reset_noise_scale
    return s * u_qpos, s * z_qvel


def reset_noise_jax(spec: TaskSpec, key, nq: int, nv: int):
    """``reset_noise`` drawn with a JAX key: ``(qpos_noise [nq], qvel_noise [nv])`` (the jittable
    envs' ``reset``)."""
    import jax

    key_q, key_v = jax.random.split(key)
    u = jax.random.uniform(key_q, (nq,), minval=-1.0, maxval=1.0)
    if spec.qvel_noise == "uniform":
        z = jax.random.uniform(key_v, (nv,), minval=-1.0, maxval=1.0)
    else:
        z = jax.random.normal(key_v, (nv,))
    return reset_noise(spec, u, z)


def episode_flags(spec: TaskSpec, healthy, steps, dtype, xp: Any = np):
    """``(done, truncation)`` of one env step as Brax's ``EpisodeWrapper`` reports them:
    done = termination (unhealthy, where the task terminates), truncation = the
    ``max_episode_steps`` limit reached by ``steps`` (the episode's steps so far) without
    termination."""
    done = (1.0 - healthy.astype(dtype)) if spec.terminate_when_unhealthy else xp.zeros((), dtype)
    truncation = xp.where(steps >= spec.max_episode_steps, 1.0 - done, 0.0).astype(dtype)
    return done, truncation
