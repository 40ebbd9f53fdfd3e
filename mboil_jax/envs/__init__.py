"""True dynamics: Gymnasium v5 Hopper, HalfCheetah and Walker2d.

Two simulators implement each task from one definition (``tasks``):

* ``make(name)`` -> :class:`MjxEnv`, MJX, jittable/vmappable, Brax ``Env`` interface
  (GPU, and anything that must run inside a jitted function);
* ``make_cpu(name, num_envs)`` -> :class:`CpuVecEnv`, C MuJoCo in float64, bit-identical
  to Gymnasium, threaded over the batch (the evaluator's path on CPU).
"""

from mboil_jax.envs.tasks import TASKS, TaskSpec, get_task, termination_obs, is_healthy_obs, observation

ENV_NAMES = tuple(sorted(TASKS))


def make(name: str, **kwargs):
    """The MJX environment for ``name`` (Brax ``Env``: ``reset``, ``step``, sizes);
    ``kwargs`` go to :class:`MjxEnv` (``ls_iterations``, ``solver_iterations``)."""
    from mboil_jax.envs.mjx_env import MjxEnv

    return MjxEnv(name, **kwargs)


def make_cpu(name: str, num_envs: int = 1, num_threads: int | None = None):
    """``num_envs`` copies of ``name`` in C MuJoCo (numpy in, numpy out)."""
    from mboil_jax.envs.cpu_env import CpuVecEnv

    return CpuVecEnv(name, num_envs=num_envs, num_threads=num_threads)


__all__ = [
    "ENV_NAMES",
    "TASKS",
    "TaskSpec",
    "get_task",
    "make",
    "make_cpu",
    "observation",
    "termination_obs",
    "is_healthy_obs",
]
