"""HostMujocoEnv: C MuJoCo behind jax.pure_callback steps exactly as CpuVecEnv (hence Gymnasium),
under jit, scan and nested vmap, and serves Adversarial IL's rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mboil_jax import envs
from mboil_jax.envs.cpu_env import CpuVecEnv
from mboil_jax.envs.host_env import HostMujocoEnv, from_bits, to_bits
from mboil_jax.method.rollout import true_env_episodes, true_env_rollout


def test_bits_round_trip_is_lossless():
    x = np.array([[0.1, -2.5e-300, np.pi, 1e308], [0.0, -0.0, 7.0, np.nextafter(1.0, 2.0)]])
    b = to_bits(x)
    assert b.shape == (2, 4, 2) and b.dtype == np.uint32
    np.testing.assert_array_equal(from_bits(b).view(np.uint64), x.view(np.uint64))


@pytest.mark.parametrize("name", ["hopper", "walker2d", "halfcheetah"])
def test_trajectory_is_bit_identical_to_the_c_mujoco_vector_env(name):
    """200 steps of 6 copies from Gymnasium's reset distribution under random actions: every
    float64 qpos / qvel and the float32 obs, rewards and terminations equal CpuVecEnv's."""
    B, T = 6, 200
    cpu = CpuVecEnv(name, B)
    host = HostMujocoEnv(name, num_threads=2)
    rng = np.random.default_rng(4)
    q, v = cpu.sample_initial_state(rng)
    q, v = q.astype(np.float32), v.astype(np.float32)  # the host env takes float32 starts (dataset rows)
    cpu.reset_to(q.astype(np.float64), v.astype(np.float64))
    acts = rng.uniform(-1, 1, (T, B, cpu.nu)).astype(np.float32)
    ref = {"qpos": [], "qvel": [], "obs": [], "rew": [], "term": []}
    for t in range(T):
        r = cpu.step(acts[t])
        for k, x in (("qpos", cpu.qpos.copy()), ("qvel", cpu.qvel.copy()), ("obs", r.obs), ("rew", r.reward),
                     ("term", r.terminated)):
            ref[k].append(x)

    @jax.jit
    def roll(q, v, acts):
        def body(st, a):
            nx = jax.vmap(host.step)(st, a)
            return nx, (nx.pipeline_state.qpos, nx.pipeline_state.qvel, nx.obs, nx.reward, nx.done)
        return jax.lax.scan(body, jax.vmap(host.reset_to)(q, v), acts)[1]

    qb, vb, obs, rew, done = jax.tree_util.tree_map(np.asarray, roll(q, v, acts))
    np.testing.assert_array_equal(from_bits(qb).view(np.uint64), np.stack(ref["qpos"]).view(np.uint64))
    np.testing.assert_array_equal(from_bits(vb).view(np.uint64), np.stack(ref["qvel"]).view(np.uint64))
    np.testing.assert_array_equal(obs, np.stack(ref["obs"]).astype(np.float32))
    np.testing.assert_array_equal(rew, np.stack(ref["rew"]).astype(np.float32))
    np.testing.assert_array_equal(done > 0.5, np.stack(ref["term"]))
    assert np.ptp(from_bits(qb)[:, :, 0]) > 0.05, "the bodies should move"


def _policy(act_size):
    def policy(p, obs, key):
        a = jnp.tanh(obs @ p) + 0.3 * jax.random.normal(key, obs.shape[:-1] + (act_size,))
        return jnp.clip(a, -1.0, 1.0), {"raw_action": a}
    return policy


def test_lanes_of_one_vmapped_rollout_equal_each_lane_alone():
    """Seeds are a vmap axis (lanes x rollouts: two levels of vmap around the callback): lane i
    of the vmapped call equals the call for lane i alone, bit for bit."""
    env = HostMujocoEnv("hopper", num_threads=2)
    cpu = CpuVecEnv("hopper", 8)
    q, v = cpu.sample_initial_state(np.random.default_rng(0))
    starts = jnp.asarray(np.concatenate([q, v], 1), jnp.float32)
    p = jnp.asarray(np.random.default_rng(1).normal(size=(11, 3)) * 0.5, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    pol = _policy(3)
    one = lambda k: true_env_rollout(env, pol, p, starts, 12, k)  # noqa: E731
    lanes = jax.jit(jax.vmap(one))(keys)
    for i in range(3):
        alone = jax.jit(one)(keys[i])
        for a, b in zip(jax.tree_util.tree_leaves(alone), jax.tree_util.tree_leaves(lanes)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[i])
    assert np.asarray(lanes.terminated).any() or np.asarray(lanes.valid).all()


def test_rollout_matches_the_mjx_rollout_over_a_short_horizon():
    """Both simulators implement one task: from the same start states and actions, 5 steps of
    the host env and of MJX agree to float32 accuracy (MJX is float32, its line search capped)."""
    host, mjx = HostMujocoEnv("hopper"), envs.make("hopper")
    cpu = CpuVecEnv("hopper", 4)
    q, v = cpu.sample_initial_state(np.random.default_rng(2))
    starts = jnp.asarray(np.concatenate([q, v], 1), jnp.float32)
    zero = lambda p, obs, key: (jnp.zeros(obs.shape[:-1] + (3,)), {})  # noqa: E731
    a = jax.jit(lambda k: true_env_rollout(host, zero, None, starts, 5, k))(jax.random.PRNGKey(0))
    b = jax.jit(lambda k: true_env_rollout(mjx, zero, None, starts, 5, k))(jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(a.next_obs), np.asarray(b.next_obs), atol=2e-3, rtol=1e-3)


def test_whole_episodes_reset_on_termination_on_the_host_env():
    """advil_episodes on the host env: the falling policy ends episodes and the copies restart."""
    env = HostMujocoEnv("hopper")
    full = lambda p, obs, key: (jnp.ones(obs.shape[:-1] + (3,)), {})  # noqa: E731
    roll = jax.jit(lambda k: true_env_episodes(env, full, None, 3, 40, k))(jax.random.PRNGKey(3))
    term = np.asarray(roll.terminated)
    assert term.sum() >= 3
    t, n = np.argwhere(term[:-1])[0]
    assert not np.array_equal(np.asarray(roll.obs)[t + 1, n], np.asarray(roll.next_obs)[t, n])


def test_non_finite_actions_are_refused():
    env = HostMujocoEnv("hopper")
    st = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(Exception, match="NaN or Inf"):
        jax.block_until_ready(env.step(st, jnp.full((3,), jnp.nan)))


def test_auto_picks_c_mujoco_on_the_cpu_and_names_are_checked():
    assert jax.default_backend() == "cpu"
    assert envs.resolve_true_env_sim("auto") == "mujoco" and envs.resolve_true_env_sim("mjx") == "mjx"
    assert isinstance(envs.make_true_env("hopper", "auto"), HostMujocoEnv)
    with pytest.raises(ValueError, match="one of"):
        envs.resolve_true_env_sim("brax")
