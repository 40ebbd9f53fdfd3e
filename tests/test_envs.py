"""Conformance of our simulators with Gymnasium's v5 envs, and env API properties."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mboil_jax import envs
from mboil_jax.envs import conformance

NAMES = ["hopper", "halfcheetah", "walker2d"]


@pytest.mark.parametrize("name", NAMES)
def test_mjcf_is_gymnasiums_own_file(name):
    g = envs.make_gymnasium(name).unwrapped
    spec = envs.get_task(name)
    assert os.path.samefile(g.fullpath, spec.xml_path)
    assert g.frame_skip == spec.frame_skip
    assert g.dt == pytest.approx(envs.make_cpu(name).dt)
    assert g.observation_space.shape == (envs.make_cpu(name).observation_size,)


@pytest.fixture(scope="module", params=NAMES)
def reference(request):
    name = request.param
    return name, conformance.reference_rollouts(name, num_states=10, num_steps=200)


def test_cpu_path_matches_gymnasium_200_steps(reference):
    name, ref = reference
    err = conformance.max_errors(conformance.cpu_rollouts(name, ref), ref)
    assert err["obs"] <= 1e-9 and err["reward"] <= 1e-9, err
    assert err["termination_mismatches"] == 0


# MJX (float32) agrees with Gymnasium to the 1e-4 bar for Hopper. For Walker2d and
# HalfCheetah it does not: float32 rounding is amplified at contact events (their joint
# velocities reach tens of rad/s). The same code under float64 agrees to ~1e-10
# (test_mjx_path_in_float64_matches_gymnasium), so the gap is precision, not the model.
# These two are strict xfails: they fail the suite if the gap ever closes, so the
# README's claim is kept true.
MJX_XFAIL = {"walker2d", "halfcheetah"}


def test_mjx_path_matches_gymnasium_20_steps(reference):
    name, ref = reference
    err = conformance.max_errors(conformance.mjx_rollouts(name, ref), ref, steps=20)
    ok = err["obs"] <= 1e-4 and err["reward"] <= 1e-4 and err["termination_mismatches"] == 0
    if name in MJX_XFAIL:
        assert not ok, f"MJX {name} now meets the 1e-4 bar ({err}): update MJX_XFAIL and the README"
        pytest.xfail(f"MJX {name} differs from C MuJoCo: {err}")
    assert ok, err


def test_float32_state_rounding_alone_exceeds_the_mjx_bar_where_mjx_misses_it(reference):
    """The floor under any float32 simulator: Gymnasium's own float64 physics with its
    state rounded to float32 after every physics step. On Walker2d and HalfCheetah (the
    MJX_XFAIL tasks) that rounding alone moves the observations by more than the 1e-4 bar
    within the 20 steps, so no float32 path can meet it there; on Hopper it stays below."""
    name, ref = reference
    floor = conformance.float32_floor_rollouts(name, ref)
    err = conformance.max_errors(floor, ref, steps=20)
    assert err["obs"] > 0.0  # the rounding took effect
    assert err["termination_mismatches"] == 0
    if name in MJX_XFAIL:
        assert err["obs"] > 1e-4, err
    else:
        assert err["obs"] <= 1e-4 and err["reward"] <= 1e-4, err


def test_mjx_line_search_cap_leaves_hopper_trajectories_unchanged():
    """The MJX path's only MJCF change (ls_iterations 8 instead of 50) gives bit-identical
    observations and rewards over the 200 conformance steps (hopper; walker2d and
    halfcheetah: benchmarks/RESULTS.md)."""
    name = "hopper"
    ref = conformance.reference_rollouts(name, num_states=10, num_steps=200)
    from mboil_jax.envs.mjx_env import LS_ITERATIONS

    assert LS_ITERATIONS == 8 and envs.make(name).mj_model.opt.ls_iterations == 8
    capped = conformance.mjx_rollouts(name, ref)
    gym = conformance.mjx_rollouts(name, ref, ls_iterations=50)
    np.testing.assert_array_equal(capped["obs"], gym["obs"])
    np.testing.assert_array_equal(capped["reward"], gym["reward"])
    with pytest.raises(ValueError, match="ls_iterations"):
        envs.make(name, ls_iterations=0)
    # the Newton-iteration cap is opt-in: the default keeps the MJCF's 100
    assert envs.make(name).mj_model.opt.iterations == 100
    assert envs.make(name, solver_iterations=4).mj_model.opt.iterations == 4
    with pytest.raises(ValueError, match="solver_iterations"):
        envs.make(name, solver_iterations=0)


@pytest.mark.parametrize("name", NAMES)
def test_episode_returns_match_gymnasium(name):
    rets, starts, acts = conformance.gymnasium_episode_returns(name, num_episodes=20)
    ours = conformance.episode_returns(name, starts, acts, backend="cpu")
    np.testing.assert_allclose(ours, rets, rtol=1e-2)


def test_mjx_hopper_episode_returns_within_5_percent():
    rets, starts, acts = conformance.gymnasium_episode_returns("hopper", num_episodes=20)
    ours = conformance.episode_returns("hopper", starts, acts, backend="mjx")
    np.testing.assert_allclose(ours, rets, rtol=5e-2)


def test_mjx_step_compiles_once_and_reports_truncation():
    env = envs.make("hopper")
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    for _ in range(3):
        s = step(s, jnp.zeros(env.action_size))
    s2 = jax.jit(env.reset)(jax.random.PRNGKey(1))
    step(s2, jnp.ones(env.action_size) * 0.1)
    assert step._cache_size() == 1
    assert float(s.info["steps"]) == 3.0
    # truncation at the time limit, separate from termination
    s_late = s.replace(info=dict(s.info, steps=jnp.asarray(999.0, jnp.float32)))
    s_next = step(s_late, jnp.zeros(env.action_size))
    assert float(s_next.info["truncation"]) == 1.0 - float(s_next.done)


def test_cpu_reset_distribution_and_truncation():
    env = envs.make_cpu("hopper", num_envs=4)
    obs = env.reset(np.random.default_rng(0))
    assert obs.shape == (4, 11)
    assert np.all(np.abs(env.qpos - env.init_qpos) <= 5e-3)
    env.steps[:] = 999
    res = env.step(np.zeros((4, 3)))
    assert np.all(res.truncated == ~res.terminated)


def test_termination_from_observations_matches_true_rule():
    """On states of the true env, the observation-only termination equals the env's flag."""
    name = "hopper"
    ref = conformance.reference_rollouts(name, num_states=5, num_steps=100)
    pred = envs.termination_obs(envs.get_task(name), ref["obs"])
    np.testing.assert_array_equal(pred, ref["terminated"])
    assert not envs.termination_obs(envs.get_task("halfcheetah"), np.zeros((3, 17))).any()


@pytest.mark.parametrize("name", NAMES)
def test_mjx_path_in_float64_matches_gymnasium(name):
    """Under jax_enable_x64 our MJX envs reproduce Gymnasium's C-MuJoCo rollouts (10
    states x 20 steps) to 1e-8: the MJX implementation is exact up to precision. One task per
    test, so that the test workers share them."""
    import json
    import os
    import subprocess
    import sys

    code = ("import json, sys; from mboil_jax.envs import conformance as c\n"
            "ref = c.reference_rollouts(sys.argv[1], num_states=10, num_steps=20)\n"
            "print(json.dumps(c.max_errors(c.mjx_rollouts(sys.argv[1], ref), ref)))")
    env = dict(os.environ, JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", code, name], env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    err = json.loads(p.stdout.strip().splitlines()[-1])
    assert err["obs"] <= 1e-8 and err["reward"] <= 1e-8 and err["termination_mismatches"] == 0, (name, err)


def test_gymnasium_reference_and_every_cli_module_work_without_rendering_libraries():
    """A headless GPU machine may lack glfw (Gymnasium's MuJoCo envs import it through their
    renderer at construction): the reference env and every command-line module still work."""
    import subprocess
    import sys

    code = """
import importlib, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('glfw', 'imageio'):
            raise ImportError(f'{name} blocked for this test')
        return None
sys.meta_path.insert(0, Block())
for m in ('mboil_jax.train', 'mboil_jax.batch', 'mboil_jax.data.__main__', 'mboil_jax.experts', 'mboil_jax.evaluate',
          'mboil_jax.diagnose', 'mboil_jax.envs.conformance', 'mboil_jax.bc_budget'):
    importlib.import_module(m)
from mboil_jax import envs
env = envs.make_gymnasium('hopper', time_limit=5)
obs, _ = env.reset(seed=0)
steps = 0
done = False
while not done:
    obs, r, term, trunc, _ = env.step(env.action_space.sample())
    steps += 1
    done = term or trunc
try:
    env.unwrapped.mujoco_renderer.render('rgb_array')
except RuntimeError as e:
    print('render refused:', e)
assert 'glfw' not in sys.modules and steps <= 5
print('ok', steps)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "render refused" in p.stdout and "ok" in p.stdout
