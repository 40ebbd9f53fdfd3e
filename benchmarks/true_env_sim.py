"""Adversarial IL's true-env rollout on its two simulators: MJX vs C MuJoCo behind a callback.

Times ``method.rollout.true_env_rollout`` (the advil epoch's env part: N rollouts x H steps
from dataset-like start states, a 2x256 tanh policy sampling each step), jitted and
vmapped over ``--lanes`` seeds, warm, on ``mjx`` (``MjxEnv``) and ``mujoco``
(``HostMujocoEnv``). Start states are Gymnasium reset states advanced 50 random-action
steps, so the bodies are moving and in contact as in behaviour data.

    python benchmarks/true_env_sim.py [--envs hopper walker2d halfcheetah] [--rollouts 1000] [--lanes 1] [--horizon 10] [--sims mjx mujoco] [--floor]

Last line: JSON ``{"hopper": {"mjx_steps_per_s": S, "mujoco_steps_per_s": S,
"mujoco_over_mjx": R, "mjx_compile_s": T, "floor_steps_per_s": F (with --floor), ...}, ...}``;
steps are env steps (lanes x N x H per call), per second of warm wall time; the floor is
``CpuVecEnv`` stepping as many copies under random actions, without JAX.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import mboil_jax  # noqa: F401  (before jax: importing it sets XLA_FLAGS before JAX starts)
import numpy as np


def start_states(name: str, n: int, seed: int = 0) -> np.ndarray:
    """``[n, nq + nv]`` states: Gymnasium resets advanced 50 random-action steps (reset on a fall)."""
    from mboil_jax.envs import make_cpu

    env = make_cpu(name, num_envs=n)
    rng = np.random.default_rng(seed)
    env.reset(rng)
    for _ in range(50):
        r = env.step(rng.uniform(-1, 1, size=(n, env.action_size)))
        done = r.terminated | r.truncated
        if done.any():
            env.reset_where(done, rng)
    out = np.concatenate([env.qpos, env.qvel], 1).astype(np.float32)
    env.close()
    return out


def time_sim(name: str, sim: str, starts, lanes: int, horizon: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from mboil_jax.envs import make_true_env
    from mboil_jax.method.rollout import true_env_rollout

    env = make_true_env(name, sim)
    d, a = env.observation_size, env.action_size
    rng = np.random.default_rng(1)
    params = {"w0": jnp.asarray(rng.normal(size=(d, 256)) * 0.1, jnp.float32),
              "w1": jnp.asarray(rng.normal(size=(256, 256)) * 0.06, jnp.float32),
              "w2": jnp.asarray(rng.normal(size=(256, a)) * 0.06, jnp.float32)}

    def policy(p, obs, key):
        h = jnp.tanh(jnp.tanh(obs @ p["w0"]) @ p["w1"])
        act = jnp.tanh(h @ p["w2"]) + 0.3 * jax.random.normal(key, h.shape[:-1] + (a,))
        return jnp.clip(act, -1.0, 1.0), {}

    def one(p, start, key):
        roll = true_env_rollout(env, policy, p, start, horizon, key)
        return roll.next_obs.sum(), roll.valid.sum()

    fn = jax.jit(jax.vmap(one, in_axes=(None, None, 0)))
    keys = jax.random.split(jax.random.PRNGKey(0), lanes)
    s = jnp.asarray(starts)
    t = time.perf_counter()
    jax.block_until_ready(fn(params, s, keys))
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    for r in range(repeats):
        out = fn(params, s, jax.random.split(jax.random.PRNGKey(r + 1), lanes))
    jax.block_until_ready(out)
    el = (time.perf_counter() - t) / repeats
    return {"steps_per_s": lanes * s.shape[0] * horizon / el, "call_s": el, "compile_s": compile_s}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "halfcheetah"])
    ap.add_argument("--sims", nargs="+", default=["mjx", "mujoco"], choices=["mjx", "mujoco"])
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--lanes", type=int, default=1)
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--floor", action="store_true",
                    help="also time CpuVecEnv alone at lanes x rollouts copies (key floor_steps_per_s)")
    args = ap.parse_args(argv)
    import jax

    out: dict = {}
    for name in args.envs:
        starts = start_states(name, args.rollouts)
        row: dict = {}
        for sim in args.sims:
            r = time_sim(name, sim, starts, args.lanes, args.horizon, args.repeats)
            row.update({f"{sim}_{k}": round(v, 3) for k, v in r.items()})
            print(f"{name} {sim}: {r['steps_per_s']:,.0f} env steps/s ({r['call_s']:.2f} s a call of "
                  f"{args.lanes} x {args.rollouts} x {args.horizon}; compile {r['compile_s']:.1f} s)", flush=True)
        if args.floor:
            from envs_throughput import cpu_throughput  # CpuVecEnv alone, random actions, reset on a fall

            row["floor_steps_per_s"] = round(cpu_throughput(name, args.lanes * args.rollouts, args.horizon * args.repeats), 1)
            print(f"{name} CpuVecEnv alone: {row['floor_steps_per_s']:,.0f} env steps/s", flush=True)
        if "mjx_steps_per_s" in row and "mujoco_steps_per_s" in row:
            row["mujoco_over_mjx"] = round(row["mujoco_steps_per_s"] / row["mjx_steps_per_s"], 2)
        out[name] = row
    out["_meta"] = {"backend": jax.default_backend(), "device": str(jax.devices()[0]),
                    "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
                    "rollouts": args.rollouts, "lanes": args.lanes, "horizon": args.horizon}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
