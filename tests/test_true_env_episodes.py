"""advil_episodes' rollouts: whole episodes in MJX from the env's reset distribution, a copy
reset when its episode terminates (the authors' ``rollout_real_ppo``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mboil_jax import envs
from mboil_jax.envs.tasks import termination_obs
from mboil_jax.method.rollout import true_env_episodes

N, L = 3, 40


@pytest.fixture(scope="module")
def hopper_episodes():
    env = envs.make("hopper")

    def policy(params, obs, key):  # full thrust on every joint: the hopper falls within a few dozen steps
        return jnp.ones((obs.shape[0], env.action_size)), {"logp": jnp.zeros(obs.shape[0])}

    roll = jax.jit(lambda k: true_env_episodes(env, policy, None, N, L, k))(jax.random.PRNGKey(3))
    # jitted: MJX's reset run op by op costs ~60 s of tiny compiles on a 2-core CPU
    first = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(9), 64)).obs
    return env, jax.tree_util.tree_map(np.asarray, roll), np.asarray(first)


def test_shapes_and_every_step_valid(hopper_episodes):
    _, roll, _ = hopper_episodes
    assert roll.obs.shape == (L, N, 11) and roll.actions.shape == (L, N, 3) and roll.next_obs.shape == (L, N, 11)
    assert roll.valid.all() and (roll.uncertainty == 0).all()


def test_terminated_copies_restart_from_d0_and_the_others_step_on(hopper_episodes):
    _, roll, first = hopper_episodes
    term = roll.terminated
    assert term.sum() >= N, f"the falling policy should end at least one episode per copy in {L} steps: {term.sum(0)}"
    lo, hi = first.min(0), first.max(0)  # d0's observations: qpos, qvel near the model's initial state
    slack = 0.02 * (hi - lo) + 1e-3
    in_d0 = lambda o: np.all((o >= lo - slack) & (o <= hi + slack), -1)  # noqa: E731
    assert in_d0(roll.obs[0]).all()
    for t in range(L - 1):
        for n in range(N):
            if term[t, n]:  # a new episode: a d0 state, not where the fallen one ended
                assert in_d0(roll.obs[t + 1, n]) and not in_d0(roll.next_obs[t, n])
            else:
                np.testing.assert_array_equal(roll.obs[t + 1, n], roll.next_obs[t, n])


def test_truncated_only_at_the_last_step_where_alive(hopper_episodes):
    _, roll, _ = hopper_episodes
    assert not roll.truncated[:-1].any()
    np.testing.assert_array_equal(roll.truncated[-1], ~roll.terminated[-1])


def test_terminations_follow_the_task_rule(hopper_episodes):
    """Hopper is healthy while z > 0.7 and |angle| < 0.2 (and the state in range): every terminated
    step's next state breaks that, and no other step's does."""
    env, roll, _ = hopper_episodes
    np.testing.assert_array_equal(roll.terminated, termination_obs(env.spec, roll.next_obs))


def test_length_beyond_the_episode_limit_is_refused():
    env = envs.make("hopper")
    with pytest.raises(ValueError, match="episode limit"):
        true_env_episodes(env, None, None, 1, 1001, jax.random.PRNGKey(0))


def test_episode_envs_follow_the_step_budget_and_refuse_what_does_not_fit():
    """--algo advil_episodes: copies = rollouts x horizon / episode steps (advil's env steps per
    epoch); the epoch config gets them; misuse is a UserError naming the flag."""
    from mboil_jax.errors import UserError
    from mboil_jax.run.config import TrainConfig
    from mboil_jax.run.inputs import episode_envs

    assert episode_envs(TrainConfig(algo="advil_episodes")) == (50, 1000)
    assert episode_envs(TrainConfig(algo="advil_episodes", rollouts=2, horizon=15, episode_steps=15)) == (2, 15)
    assert episode_envs(TrainConfig(algo="advil")) == (0, 0)
    for cfg, needle in ((TrainConfig(episode_steps=20), "applies to --algo advil_episodes only"),
                        (TrainConfig(algo="advil_episodes", episode_steps=1001), "must be <= 1000"),
                        (TrainConfig(algo="advil_episodes", rollouts=4, horizon=10), "at least --episode-steps (1000)")):
        with pytest.raises(UserError, match=needle.replace("(", r"\(").replace(")", r"\)")):
            episode_envs(cfg)
