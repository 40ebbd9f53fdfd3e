"""True dynamics: Gymnasium v5 Hopper, HalfCheetah and Walker2d.

Two simulators implement each task from one definition (``tasks``):

* ``make(name)`` -> :class:`MjxEnv`, MJX, jittable/vmappable, Brax ``Env`` interface
  (GPU, and anything that must run inside a jitted function);
* ``make_cpu(name, num_envs)`` -> :class:`CpuVecEnv`, C MuJoCo in float64, bit-identical
  to Gymnasium, threaded over the batch (the evaluator's path on CPU);
* ``make_true_env(name, sim)`` -> the simulator Adversarial IL rolls out in: ``MjxEnv`` or
  :class:`HostMujocoEnv` (C MuJoCo behind ``jax.pure_callback``, jittable like MJX).
"""

from mboil_jax.envs.tasks import TASKS, TaskSpec, get_task, termination_obs, is_healthy_obs, observation

ENV_NAMES = tuple(sorted(TASKS))


def make(name: str, **kwargs):
    """The MJX environment for ``name`` (Brax ``Env``: ``reset``, ``step``, sizes);
    ``kwargs`` go to :class:`MjxEnv` (``ls_iterations``, ``solver_iterations``)."""
    from mboil_jax.envs.mjx_env import MjxEnv

    return MjxEnv(name, **kwargs)


TRUE_ENV_SIMS = ("auto", "mjx", "mujoco")


def resolve_true_env_sim(sim: str) -> str:
    """``auto`` -> ``mujoco`` where JAX's default backend is the CPU (C MuJoCo steps 30-35x
    as many env steps per second there as MJX: ``benchmarks/true_env_sim.py``), else ``mjx``."""
    if sim not in TRUE_ENV_SIMS:
        raise ValueError(f"true-env simulator must be one of {TRUE_ENV_SIMS}, got {sim!r}")
    if sim != "auto":
        return sim
    import jax

    return "mujoco" if jax.default_backend() == "cpu" else "mjx"


def make_true_env(name: str, sim: str = "auto"):
    """The jittable true environment for ``name`` on simulator ``sim`` (``TRUE_ENV_SIMS``):
    ``MjxEnv`` (float32 MJX) or ``HostMujocoEnv`` (float64 C MuJoCo, Gymnasium's trajectories)."""
    if resolve_true_env_sim(sim) == "mjx":
        return make(name)
    from mboil_jax.envs.host_env import HostMujocoEnv

    return HostMujocoEnv(name)


def make_gymnasium(name: str, time_limit: int | None = None):
    """Gymnasium's own v5 env for ``name`` (with its TimeLimit wrapper, ``time_limit`` steps
    instead of the task's where given), the reference our two
    simulators are checked against. Gymnasium's MuJoCo envs build a renderer when they are
    constructed, which imports ``glfw``; nothing here renders, so where ``glfw`` cannot be
    imported (a headless machine without it) a stand-in renderer that refuses to render is
    installed first, and evaluation runs unchanged."""
    import sys
    import types

    try:
        import glfw  # noqa: F401
    except Exception:  # missing, or its shared library does not load
        name_ = "gymnasium.envs.mujoco.mujoco_rendering"
        if name_ not in sys.modules or not hasattr(sys.modules[name_], "MujocoRenderer"):
            stub = types.ModuleType(name_)
            stub.MujocoRenderer = _NoRenderer
            sys.modules[name_] = stub
    import gymnasium as gym

    env = gym.make(get_task(name).gym_id)
    if time_limit is not None:  # replaces the task's TimeLimit (the outermost wrapper gym.make adds)
        if not isinstance(env, gym.wrappers.TimeLimit):
            raise RuntimeError(f"make_gymnasium: expected gym.make to wrap {name} in TimeLimit, got {env}")
        env = gym.wrappers.TimeLimit(env.env, time_limit)
    return env


class _NoRenderer:
    """Stands in for Gymnasium's ``MujocoRenderer`` where glfw is unavailable."""

    def __init__(self, *args, **kwargs):
        pass

    def render(self, *args, **kwargs):
        raise RuntimeError("rendering is unavailable: glfw could not be imported")

    def close(self):
        pass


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
    "make_true_env",
    "resolve_true_env_sim",
    "TRUE_ENV_SIMS",
    "make_gymnasium",
    "observation",
    "termination_obs",
    "is_healthy_obs",
]
