"""Conformance of our simulators with Gymnasium's own v5 environments.

Used by ``tests/test_envs.py`` and printable as a report:
``python -m mboil_jax.envs.conformance`` (JSON, one line per task).
"""

from __future__ import annotations

import json

import numpy as np

from mboil_jax.envs import make_gymnasium, tasks


def reference_rollouts(name: str, num_states: int, num_steps: int, seed: int = 0):
    """Gymnasium rollouts from ``num_states`` reset seeds under shared uniform actions.

    The unwrapped env keeps stepping after termination so every flag is compared.
    Returns dict of arrays: qpos0 ``[S, nq]``, qvel0 ``[S, nv]``, actions ``[S, T, nu]``,
    obs ``[S, T, obs_dim]``, reward ``[S, T]``, terminated ``[S, T]``.
    """
    env = make_gymnasium(name).unwrapped
    rng = np.random.default_rng(seed)
    out = {k: [] for k in ("qpos0", "qvel0", "actions", "obs", "reward", "terminated")}
    for i in range(num_states):
        env.reset(seed=seed * 1000 + i)
        out["qpos0"].append(env.data.qpos.copy())
        out["qvel0"].append(env.data.qvel.copy())
        acts = rng.uniform(-1.0, 1.0, size=(num_steps, env.model.nu))
        out["actions"].append(acts)
        _append_steps(out, env, acts)
    env.close()
    return {k: np.asarray(v) for k, v in out.items()}


def _append_steps(out: dict, env, actions) -> None:
    """Steps the unwrapped ``env`` through ``actions`` (on past termination) and appends
    one episode's obs / reward / terminated lists to ``out``."""
    obs, rew, term = [], [], []
    for a in actions:
        o, r, te, _, _ = env.step(a)
        obs.append(o)
        rew.append(r)
        term.append(te)
    out["obs"].append(obs)
    out["reward"].append(rew)
    out["terminated"].append(term)


def cpu_rollouts(name: str, ref: dict):
    """Our C-MuJoCo env from the reference's start states and actions (batched)."""
    from mboil_jax.envs import make_cpu

    n, t = ref["actions"].shape[:2]
    env = make_cpu(name, num_envs=n)
    env.reset_to(ref["qpos0"], ref["qvel0"])
    obs, rew, term = [], [], []
    for k in range(t):
        res = env.step(ref["actions"][:, k])
        obs.append(res.obs)
        rew.append(res.reward)
        term.append(res.terminated)
    env.close()
    return {"obs": np.stack(obs, 1), "reward": np.stack(rew, 1), "terminated": np.stack(term, 1)}


def mjx_rollouts(name: str, ref: dict, **env_kwargs):
    """Our MJX env (``make(name, **env_kwargs)``) from the reference's start states and
    actions (vmapped, one jit)."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.envs import make

    env = make(name, **env_kwargs)

    @jax.jit
    def run(qpos0, qvel0, actions):
        state = jax.vmap(env.reset_to)(qpos0, qvel0)

        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.reward, s.done)

        _, (o, r, d) = jax.lax.scan(body, state, jnp.swapaxes(actions, 0, 1))
        return o, r, d

    o, r, d = run(jnp.asarray(ref["qpos0"], env.dtype), jnp.asarray(ref["qvel0"], env.dtype),
                  jnp.asarray(ref["actions"], env.dtype))  # float32, or float64 under jax_enable_x64
    return {
        "obs": np.swapaxes(np.asarray(o), 0, 1),
        "reward": np.swapaxes(np.asarray(r), 0, 1),
        "terminated": np.swapaxes(np.asarray(d), 0, 1) > 0.5,
    }


def _to_float32(x):
    """``x`` rounded to the nearest float32 values, kept as float64 arrays."""
    return np.asarray(x, np.float64).astype(np.float32).astype(np.float64)


def float32_rounded_env(name: str):
    """Gymnasium's v5 env whose state is rounded to float32 after every physics step.

    The physics stays Gymnasium's float64 ``mj_step``; only ``qpos``, ``qvel`` and the
    solver's warm start are stored as float32 would store them. Its distance from
    Gymnasium is the error any simulator that keeps its state in float32 starts from
    (the floor under the float32 MJX path's error), before its own float32 arithmetic.
    """
    import mujoco

    env = make_gymnasium(name)
    u = env.unwrapped

    def step_simulation(ctrl, n_frames):
        u.data.ctrl[:] = ctrl
        for _ in range(n_frames):
            mujoco.mj_step(u.model, u.data)
            for field in (u.data.qpos, u.data.qvel, u.data.qacc_warmstart):
                field[:] = _to_float32(field)
        mujoco.mj_rnePostConstraint(u.model, u.data)

    u._step_mujoco_simulation = step_simulation
    return env


def float32_floor_rollouts(name: str, ref: dict):
    """:func:`float32_rounded_env` from the reference's start states and actions, both
    rounded to float32 (as a float32 simulator receives them). Same keys as
    :func:`reference_rollouts`' obs / reward / terminated."""
    u = float32_rounded_env(name).unwrapped
    out = {k: [] for k in ("obs", "reward", "terminated")}
    for qpos0, qvel0, acts in zip(ref["qpos0"], ref["qvel0"], ref["actions"]):
        u.reset(seed=0)
        u.set_state(_to_float32(qpos0), _to_float32(qvel0))
        _append_steps(out, u, _to_float32(acts))
    return {k: np.asarray(v) for k, v in out.items()}


def float32_floor_returns(name: str, starts, actions) -> np.ndarray:
    """Returns of :func:`float32_rounded_env` episodes (float32-rounded start states and
    actions; an episode ends at termination or truncation, as Gymnasium's)."""
    env = float32_rounded_env(name)
    u = env.unwrapped
    rets = []
    for (qpos0, qvel0), acts in zip(starts, actions):
        env.reset(seed=0)
        u.set_state(_to_float32(qpos0), _to_float32(qvel0))
        rets.append(_episode_return(env, _to_float32(acts)))
    env.close()
    return np.asarray(rets)


def _episode_return(env, actions) -> float:
    """Sum of rewards of the wrapped Gymnasium ``env`` under ``actions`` until it
    terminates or truncates."""
    ret = 0.0
    for a in actions:
        _, r, te, tr, _ = env.step(a)
        ret += r
        if te or tr:
            break
    return ret


def _max_rel_err(ours, ref) -> float:
    """Largest relative error of returns ``ours`` against ``ref``."""
    return float(np.max(np.abs(ours - ref) / np.maximum(np.abs(ref), 1e-8)))


def max_errors(ours: dict, ref: dict, steps: int | None = None) -> dict:
    """Max absolute observation/reward error and count of termination mismatches."""
    sl = slice(None, steps)
    return {
        "obs": float(np.abs(ours["obs"][:, sl] - ref["obs"][:, sl]).max()),
        "reward": float(np.abs(ours["reward"][:, sl] - ref["reward"][:, sl]).max()),
        "termination_mismatches": int((ours["terminated"][:, sl] != ref["terminated"][:, sl]).sum()),
    }


def gymnasium_episode_returns(name: str, num_episodes: int, seed: int = 0):
    """Returns of Gymnasium random-action episodes; also their start states and actions."""
    env = make_gymnasium(name)
    rng = np.random.default_rng(seed + 12345)
    rets, starts, actions = [], [], []
    for i in range(num_episodes):
        env.reset(seed=seed * 1000 + 500 + i)
        u = env.unwrapped
        starts.append((u.data.qpos.copy(), u.data.qvel.copy()))
        acts = rng.uniform(-1.0, 1.0, size=(1000, u.model.nu))
        rets.append(_episode_return(env, acts))
        actions.append(acts)
    env.close()
    return np.asarray(rets), starts, np.asarray(actions)


def episode_returns(name: str, starts, actions, backend: str, **env_kwargs) -> np.ndarray:
    """Our returns for the same start states/actions (episodes end at termination or 1000)."""
    n = len(starts)
    qpos0 = np.stack([s[0] for s in starts])
    qvel0 = np.stack([s[1] for s in starts])
    if backend == "cpu":
        from mboil_jax.envs import make_cpu

        env = make_cpu(name, num_envs=n)
        env.reset_to(qpos0, qvel0)
        ret, alive = np.zeros(n), np.ones(n, bool)
        for k in range(actions.shape[1]):
            res = env.step(actions[:, k])
            ret += res.reward * alive
            alive &= ~(res.terminated | res.truncated)
            if not alive.any():
                break
        env.close()
        return ret
    ref = {"qpos0": qpos0, "qvel0": qvel0, "actions": actions}
    out = mjx_rollouts(name, ref, **env_kwargs)
    done = out["terminated"]
    alive = np.concatenate([np.ones((n, 1), bool), np.cumsum(done, 1)[:, :-1] == 0], 1)
    return (out["reward"] * alive).sum(1)


def report(name: str, num_states: int = 10, steps: int = 200, episodes: int = 20,
           compare_ls: tuple[int, ...] = (), float32_floor: bool = False) -> dict:
    """Errors of both paths against Gymnasium; ``compare_ls``: also run the MJX path with
    these line-search caps and report how far each is from the default-cap MJX path;
    ``float32_floor``: also report :func:`float32_rounded_env`'s errors (the floor under
    any float32 simulator's)."""
    ref = reference_rollouts(name, num_states, steps)
    rets, starts, acts = gymnasium_episode_returns(name, episodes)
    out = {"env": name, "cpu": max_errors(cpu_rollouts(name, ref), ref)}
    mjx = mjx_rollouts(name, ref)
    out["mjx_20_steps"] = max_errors(mjx, ref, steps=20)
    out["mjx_all_steps"] = max_errors(mjx, ref)
    ours = {backend: episode_returns(name, starts, acts, backend) for backend in ("cpu", "mjx")}
    for backend, r in ours.items():
        out[f"{backend}_return_rel_err"] = _max_rel_err(r, rets)
    if float32_floor:
        floor = float32_floor_rollouts(name, ref)
        out["float32_floor_20_steps"] = max_errors(floor, ref, steps=20)
        out["float32_floor_all_steps"] = max_errors(floor, ref)
        out["float32_floor_return_rel_err"] = _max_rel_err(float32_floor_returns(name, starts, acts), rets)
    for ls in compare_ls:
        other = mjx_rollouts(name, ref, ls_iterations=ls)
        r = episode_returns(name, starts, acts, "mjx", ls_iterations=ls)
        out[f"mjx_ls{ls}_vs_default"] = {"obs": float(np.abs(other["obs"] - mjx["obs"]).max()),
                                         "reward": float(np.abs(other["reward"] - mjx["reward"]).max()),
                                         "returns": float(np.abs(r - ours["mjx"]).max())}
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="conformance of both simulator paths with Gymnasium's v5 envs")
    ap.add_argument("names", nargs="*", default=sorted(tasks.TASKS))
    ap.add_argument("--compare-ls", type=int, nargs="*", default=[],
                    help="also run MJX with these line-search caps and report the difference from the default")
    ap.add_argument("--float32-floor", action="store_true",
                    help="also report the errors of Gymnasium's env with its state rounded to float32 "
                         "after every physics step (the floor under any float32 simulator's)")
    args = ap.parse_args()
    for name in args.names:
        print(json.dumps(report(name, compare_ls=tuple(args.compare_ls), float32_floor=args.float32_floor)),
              flush=True)
