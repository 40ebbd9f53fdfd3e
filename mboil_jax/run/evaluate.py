"""True-env evaluation (C MuJoCo) of stacked per-seed policies, and normalised scores.

Normalised score = (return - random) / (expert - random), with both references read
from the shipped policy manifest of the env (random = 0, expert = 1).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mboil_jax.util.validation import Range


def evaluate_seeds(env_name: str, act_fn, params, num_seeds: int, episodes: int, seed: int = 0) -> np.ndarray:
    """Returns ``[S, episodes]`` of full episodes with deterministic actions.

    ``act_fn(params [S, ...], obs [S, episodes, d]) -> [S, episodes, a]`` (jitted, vmapped).
    Every seed (lane) plays the same ``episodes`` start states, drawn from the task's
    reset distribution with ``seed``: seeds are compared on common episodes, and a lane's
    score does not depend on how many lanes are evaluated beside it.

    The episodes run on the host (C MuJoCo), and so does the policy: ``params`` are copied to
    the host's CPU device first, so the 1000 per-step policy calls neither wait behind work
    queued on an accelerator (the training's next chunk, ``host_loop.run_chunks``) nor pay a
    transfer each; on a CPU-only machine the copy is a no-op.
    """
    import jax

    from mboil_jax.envs import make_cpu
    from mboil_jax.envs.episodes import run_episodes

    params = jax.device_put(params, jax.devices("cpu")[0])

    env = make_cpu(env_name, num_envs=num_seeds * episodes)
    try:
        qpos, qvel = env.sample_initial_state(np.random.default_rng(seed), episodes)
        obs = env.reset_to(np.tile(qpos, (num_seeds, 1)), np.tile(qvel, (num_seeds, 1)))

        def act(o, t):
            a = np.asarray(act_fn(params, o.reshape(num_seeds, episodes, -1).astype(np.float32)))
            return a.reshape(num_seeds * episodes, -1)

        ret = run_episodes(env, act, obs, finite_check="evaluation").returns
    finally:
        env.close()
    return ret.reshape(num_seeds, episodes)


def reference_returns(env_name: str) -> tuple[float, float]:
    """(random, expert) mean returns from the shipped manifest."""
    from mboil_jax.expert.policies import load_manifest

    man = load_manifest(env_name)
    return float(man["random"]["return_mean"]), float(man["expert"]["return_mean"])


def expert_reference(env_name: str, expert, expert_path: str | None) -> tuple[tuple[float, float], dict]:
    """The run's score references: (random, expert) and their record. The expert reference is
    the mean return of the complete episodes of the expert dataset the demonstrations come
    from (the paper's "expert = 1" is its demonstrator); the manifest's expert return where
    the dataset has no complete episode or its mean is not above the random reference."""
    from mboil_jax.data.generate import episode_returns

    random_ret, manifest_expert = reference_returns(env_name)
    rets = episode_returns(expert)
    rec = {"random": random_ret, "manifest_expert": manifest_expert, "random_source": "the shipped manifest"}
    if len(rets) and float(rets.mean()) > random_ret:
        rec.update(expert=float(rets.mean()),
                   expert_source=f"mean return of the {len(rets)} complete episodes of {expert_path}")
    else:
        rec.update(expert=manifest_expert, expert_source="the shipped manifest (the expert dataset has "
                   + ("no complete episode)" if not len(rets) else "a mean return not above the random reference)"))
    return (rec["random"], rec["expert"]), rec


def normalise(returns, ref: tuple[float, float]):
    lo, hi = ref
    return (np.asarray(returns) - lo) / (hi - lo)


# D4RL's reference returns (d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE) for the -v2 tasks.
D4RL_REF = {"hopper": (-20.272305, 3234.3), "halfcheetah": (-280.178953, 12135.0), "walker2d": (1.629008, 4592.3)}


def evaluate_gymnasium(run_dir: str, episodes: int = 10, seed_index: int = 0, which: str | None = None,
                       max_steps: int | None = None, seed: int = 0) -> dict:
    """Runs a trained policy in Gymnasium's own v5 env; returns returns and both scores."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.envs import get_task, make_gymnasium
    from mboil_jax.envs.episodes import GymnasiumEnv, run_episodes
    from mboil_jax.run.load import load_policy, run_config

    cfg = run_config(run_dir)
    name = cfg["env"]
    act = jax.jit(load_policy(run_dir, seed_index, which))
    env = make_gymnasium(name, time_limit=max_steps)
    one = GymnasiumEnv(env)
    try:
        rets = np.asarray([run_episodes(one, lambda o, t: np.asarray(act(jnp.asarray(o, jnp.float32), None)),
                                        one.reset(seed * 1000 + i)).returns[0] for i in range(episodes)])
    finally:
        env.close()
    out = {"run_dir": run_dir, "env": name, "gym_id": get_task(name).gym_id, "episodes": episodes,
           "return_mean": float(rets.mean()), "return_std": float(rets.std()),
           "d4rl_normalised_score": float(normalise(rets.mean(), D4RL_REF[name]))}
    try:
        out["normalised_score"] = float(normalise(rets.mean(), reference_returns(name)))
    except FileNotFoundError:
        out["normalised_score"] = None
    return out


@dataclasses.dataclass(frozen=True)
class EvaluateArgs:
    """Evaluate a trained run's policy in Gymnasium's own v5 environment."""

    run_dir: str
    gymnasium: bool = True
    """evaluate in Gymnasium's env (C MuJoCo) and print our and D4RL's normalised scores"""
    episodes: int = 10
    seed_index: int = 0
    which: str | None = None
    """'bc' for the BC policy trained beside the run"""
    max_steps: int | None = None


EVALUATE_RANGES = {"episodes": Range(lo=1, integer=True), "seed_index": Range(lo=0, integer=True),
                   "max_steps": Range(lo=1, integer=True)}


def main(argv=None):
    import json
    import sys

    import tyro

    from mboil_jax.util.validation import check

    a = tyro.cli(EvaluateArgs, args=argv)
    try:
        check(a, EVALUATE_RANGES)
        print(json.dumps(evaluate_gymnasium(a.run_dir, a.episodes, a.seed_index, a.which, a.max_steps)))
    except (FileNotFoundError, ValueError, IndexError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
