"""MJX (float32, jittable, vmappable) environment with Brax's ``Env`` interface.

The same Gymnasium v5 MJCF file is loaded and put on the device with ``mjx.put_model``,
with one solver option changed (``LS_ITERATIONS``: the line search's iteration cap);
observation, reward and health rules come from ``tasks`` so both simulator paths
implement one definition. ``done`` is termination only; the
1000-step time limit is reported in ``info["truncation"]`` (Brax's ``EpisodeWrapper``
convention, which overwrites the same keys identically when it wraps this env).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import Env, State
from mujoco import mjx

from mboil_jax.envs import tasks


LS_ITERATIONS: int | None = 8
"""The one change this path makes to the v5 MJCF: the constraint solver's line search
stops after 8 iterations instead of 50 (``opt.ls_iterations``; the C-MuJoCo path keeps
50). MJX runs its line search as a ``lax.scan`` over all ``ls_iterations`` with a
``lax.cond`` inside, which a vmapped batch turns into a select: every Newton iteration
pays all 50 line-search iterations, converged or not. On the conformance rollouts (10
Gymnasium start states x 200 steps) the capped path gives bit-identical observations and
rewards to the uncapped one on all three tasks (tested for hopper in
``tests/test_envs.py``), and identical returns over 20 random-action episodes on hopper
and walker2d; it ran 2.8-3.9x faster vmapped at batch 64 and 128 on the 2-core CPU
(benchmarks/RESULTS.md). Over longer runs, rare steps whose line search needs more than 8
iterations make the two paths drift apart the way float32 rounding already does
(halfcheetah's 1000-step episode returns: up to 93 apart, where float32 MJX is already up
to 116% from Gymnasium's)."""


class MjxEnv(Env):
    """A Gymnasium v5 task simulated by ``mujoco.mjx`` (line search capped: ``LS_ITERATIONS``).

    ``reset(key)`` and ``step(state, action)`` act on one copy; wrap with ``jax.vmap``
    (or Brax's training wrappers) for batches. ``reset_to(qpos, qvel)`` starts from
    given states. All fields of the returned ``State`` are float32 with fixed (not
    weak) types, so a jitted ``step`` compiles once for states from ``reset`` and from
    ``step`` alike.
    """

    def __init__(self, name: str, ls_iterations: int | None = LS_ITERATIONS,
                 solver_iterations: int | None = None):
        """``ls_iterations``: cap on the line-search iterations of each Newton iteration on
        this path (None: the MJCF's, 50 in the v5 files); see ``LS_ITERATIONS``.
        ``solver_iterations``: cap on the Newton iterations (None, the default: the MJCF's
        100, which float32 solves never reach). Unlike the line-search cap this one changes
        trajectories (a cap of 4 stops ~0.1% of hopper's solves early); it exists to measure
        that trade (``benchmarks/envs_throughput.py --solver-iterations``), not for tasks
        that must match Gymnasium."""
        self.spec = tasks.get_task(name)
        self.mj_model = mujoco.MjModel.from_xml_path(self.spec.xml_path)
        for arg, opt_field, cap in (("ls_iterations", "ls_iterations", ls_iterations),
                                    ("solver_iterations", "iterations", solver_iterations)):
            if cap is not None:
                if cap < 1:
                    raise ValueError(f"{arg} must be >= 1, got {cap}")
                setattr(self.mj_model.opt, opt_field, cap)
        self.sys = mjx.put_model(self.mj_model)
        self.dtype = jnp.zeros(()).dtype  # float32, or float64 under jax_enable_x64
        d = mujoco.MjData(self.mj_model)
        self._init_qpos = jnp.asarray(d.qpos, dtype=self.dtype)
        self._init_qvel = jnp.asarray(d.qvel, dtype=self.dtype)
        self.dt = float(self.mj_model.opt.timestep * self.spec.frame_skip)
        self.nq, self.nv, self.nu = self.mj_model.nq, self.mj_model.nv, self.mj_model.nu

    # ------------------------------------------------------------ Brax interface
    @property
    def observation_size(self) -> int:
        return self.nq - 1 + self.nv

    @property
    def action_size(self) -> int:
        return self.nu

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        dq, dv = tasks.reset_noise_jax(self.spec, rng, self.nq, self.nv)
        return self.reset_to(self._init_qpos + dq, self._init_qvel + dv)

    def reset_to(self, qpos: jax.Array, qvel: jax.Array) -> State:
        """State at ``qpos [nq]``, ``qvel [nv]`` (vmap for batches), as Gymnasium's reset."""
        data = mjx.make_data(self.sys)
        data = data.replace(qpos=jnp.asarray(qpos, self.dtype), qvel=jnp.asarray(qvel, self.dtype))
        data = mjx.forward(self.sys, data)
        zero = jnp.zeros((), self.dtype)
        obs = tasks.observation(self.spec, data.qpos, data.qvel, jnp)
        return State(
            pipeline_state=data,
            obs=obs,
            reward=zero,
            done=zero,
            metrics={"x_velocity": zero},
            info={"steps": zero, "truncation": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        data0 = state.pipeline_state
        action = jnp.asarray(action, self.dtype)

        def physics_step(data, _):
            return mjx.step(self.sys, data.replace(ctrl=action)), None

        data, _ = jax.lax.scan(physics_step, data0, None, length=self.spec.frame_skip)
        healthy = tasks.is_healthy(self.spec, data.qpos, data.qvel, jnp)
        rew = tasks.reward(self.spec, data0.qpos[0], data.qpos[0], action, healthy, self.dt, jnp)
        steps = state.info["steps"] + 1.0
        done, truncation = tasks.episode_flags(self.spec, healthy, steps, self.dtype, jnp)
        info = dict(state.info, steps=steps, truncation=truncation)
        x_velocity = ((data.qpos[0] - data0.qpos[0]) / self.dt).astype(self.dtype)
        return state.replace(
            pipeline_state=data,
            obs=tasks.observation(self.spec, data.qpos, data.qvel, jnp),
            reward=jnp.asarray(rew, self.dtype),
            done=done,
            metrics=dict(state.metrics, x_velocity=x_velocity),
            info=info,
        )
