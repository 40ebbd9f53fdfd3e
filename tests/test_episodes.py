"""The one episode loop: returns, lengths, resets, and Gymnasium's env through it."""

import numpy as np
import pytest

from mboil_jax.envs.cpu_env import StepResult
from mboil_jax.envs.episodes import GymnasiumEnv, run_episodes


class Countdown:
    """Copy i ends (terminates) after i + 1 steps; reward = the action."""

    def __init__(self, n):
        self.left = np.arange(n) + 1

    def step(self, a):
        self.left = self.left - 1
        done = self.left <= 0
        return StepResult(obs=self.left[:, None].astype(float), reward=np.asarray(a, float)[:, 0],
                          terminated=done, truncated=np.zeros(len(done), bool), x_velocity=np.zeros(len(done)))


def test_each_copy_counts_until_its_own_end():
    ep = run_episodes(Countdown(4), lambda o, t: np.full((4, 1), 2.0), np.zeros((4, 1)))
    np.testing.assert_array_equal(ep.lengths, [1, 2, 3, 4])
    np.testing.assert_array_equal(ep.returns, [2, 4, 6, 8])
    assert ep.steps == 4


def test_reset_done_keeps_every_copy_running_for_max_steps():
    env = Countdown(2)
    resets = []

    def reset(done, obs):
        resets.append(done.copy())
        env.left = np.where(done, 3, env.left)
        return obs

    ep = run_episodes(env, lambda o, t: np.ones((2, 1)), np.zeros((2, 1)), max_steps=7, reset_done=reset)
    np.testing.assert_array_equal(ep.lengths, [7, 7])
    assert ep.steps == 7 and resets[0].tolist() == [True, False]
    with pytest.raises(ValueError, match="max_steps"):
        run_episodes(env, lambda o, t: np.ones((2, 1)), np.zeros((2, 1)), reset_done=reset)


def test_non_finite_observations_name_the_caller_and_step():
    class Bad(Countdown):
        def step(self, a):
            r = super().step(a)
            r.obs[:] = np.nan
            return r

    with pytest.raises(FloatingPointError, match="probe: .* at step 0"):
        run_episodes(Bad(2), lambda o, t: np.ones((2, 1)), np.zeros((2, 1)), finite_check="probe")


def test_gymnasium_env_through_the_loop_matches_the_vectorised_env():
    """The same episode (start state, actions) in Gymnasium's env and in CpuVecEnv: equal
    returns and lengths, both through ``run_episodes``."""
    from mboil_jax.envs import make_cpu, make_gymnasium

    g = make_gymnasium("hopper", time_limit=60)
    one = GymnasiumEnv(g)
    obs = one.reset(3)
    qpos, qvel = g.unwrapped.data.qpos.copy(), g.unwrapped.data.qvel.copy()
    acts = np.random.default_rng(0).uniform(-1, 1, (60, 1, 3))
    ep_g = run_episodes(one, lambda o, t: acts[t], obs)
    g.close()
    env = make_cpu("hopper", num_envs=1)
    ep_c = run_episodes(env, lambda o, t: acts[t], env.reset_to(qpos[None], qvel[None]), max_steps=60)
    env.close()
    assert ep_g.lengths[0] == ep_c.lengths[0] >= 2
    np.testing.assert_allclose(ep_g.returns, ep_c.returns, rtol=1e-12)
