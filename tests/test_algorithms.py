"""The jitted epoch: vmapped seed i equals a single run with seed i; no recompiles."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mboil_jax.envs import get_task
from mboil_jax.method.algorithms import Algorithm2, EpochConfig, EpochData, epoch_keys, make_chunk_fn, reward_term_metrics
from mboil_jax.method.discriminator import DiscConfig
from mboil_jax.method.dynamics import Dynamics, DynamicsConfig, Transitions
from mboil_jax.method.ppo import ActorCritic, PolicyConfig, PPOConfig

D, A = 11, 3


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    s = (rng.normal(size=(1500, D)) * 0.1).astype(np.float32)
    s[:, 0] += 1.25
    act = rng.uniform(-1, 1, (1500, A)).astype(np.float32)
    s2 = s + 0.02 * np.tanh(act @ rng.normal(size=(A, D))).astype(np.float32)
    dyn = Dynamics(D, A, DynamicsConfig(num_members=3, num_elites=2, hidden=(32, 32), weight_decay=(0, 0, 0),
                                        max_epochs=2), task=get_task("hopper"))
    model, _ = dyn.fit(Transitions(s, act, s2), jax.random.PRNGKey(0), progress=False)
    ac = ActorCritic(D, A, PolicyConfig(actor_hidden=(32, 32), critic_hidden=(32, 32)))
    algo = Algorithm2(D, A, dyn, ac, EpochConfig(horizon=4, rollouts=64), PPOConfig(minibatches=4, bc_batch=32),
                      DiscConfig(batch=64, steps=2))

    def data_for(n_seeds):
        st = lambda x: jnp.stack([jnp.asarray(x)] * n_seeds)  # noqa: E731
        return EpochData(model=jax.tree_util.tree_map(st, model), expert_obs=st(s[:100]), expert_act=st(act[:100]),
                         expert_next_obs=st(s2[:100]), expert_count=st(np.int32(100)), start_seed=st(s[:100]),
                         start_seed_count=st(np.int32(100)), start_shared=jnp.asarray(s),
                         box_lo=st(s.min(0)), box_hi=st(s.max(0)))

    return algo, data_for


def test_vmapped_seed_equals_single_run(setup):
    """Lane 1 of a 3-seed (vmapped) chunk equals a 1-seed chunk (which runs without the vmap)."""
    algo, data_for = setup
    with jax.default_matmul_precision("highest"):
        keys3 = jax.vmap(jax.random.PRNGKey)(jnp.arange(3))
        run3 = make_chunk_fn(algo)
        st3, m3 = run3(jax.vmap(algo.init)(keys3), data_for(3), epoch_keys(keys3, 0, 3))
        keys1 = keys3[1:2]
        chex.clear_trace_counter()  # a second, differently-shaped run of the guarded chunk
        run1 = make_chunk_fn(algo)
        st1, m1 = run1(jax.vmap(algo.init)(keys1), data_for(1), epoch_keys(keys1, 0, 3))
    for a, b in zip(jax.tree_util.tree_leaves(st3), jax.tree_util.tree_leaves(st1)):
        np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b[0]), atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(m3["pg_loss"][1], m1["pg_loss"][0], atol=1e-5)
    # the seeds really differ
    assert not np.allclose(np.asarray(st3.policy.actor["params"]["Dense_0"]["kernel"][0]),
                           np.asarray(st3.policy.actor["params"]["Dense_0"]["kernel"][1]))


def test_chunk_compiles_once(setup):
    algo, data_for = setup
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(2))
    chex.clear_trace_counter()
    run = make_chunk_fn(algo)
    states = jax.vmap(algo.init)(keys)
    for start in (0, 2, 4):
        states, m = run(states, data_for(2), epoch_keys(keys, start, 2))
    assert int(states.epoch[0]) == 6
    assert run._cache_size() == 1
    # a new shape would retrace: the guard turns that into an error
    with pytest.raises(AssertionError, match="traced > 1"):
        run(jax.vmap(algo.init)(jax.vmap(jax.random.PRNGKey)(jnp.arange(3))), data_for(3),
            epoch_keys(jax.vmap(jax.random.PRNGKey)(jnp.arange(3)), 0, 2))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in m.values())


def test_traced_coefficients_match_static_config_and_sweep_in_one_compile(setup):
    """lambda and the BC weight given per seed in EpochData give exactly the epoch of the
    static config with those values; a grid of them is one vmap axis (one compile)."""
    import dataclasses

    algo, data_for = setup
    keys = jax.vmap(jax.random.PRNGKey)(jnp.zeros(2, jnp.int32))  # the same seed twice
    with jax.default_matmul_precision("highest"):
        chex.clear_trace_counter()
        grid = data_for(2).replace(penalty_coef=jnp.asarray([0.0, 5.0]), bc_coef=jnp.asarray([2.0, 0.0]))
        st_g, m_g = make_chunk_fn(algo)(jax.vmap(algo.init)(keys), grid, epoch_keys(keys, 0, 2))
        for i, (lam, bc) in enumerate([(0.0, 2.0), (5.0, 0.0)]):
            static = Algorithm2(D, A, algo.dyn, algo.ac, dataclasses.replace(algo.cfg, penalty_coef=lam),
                                dataclasses.replace(algo.ppo_cfg, bc_coef=bc), algo.disc_cfg)
            chex.clear_trace_counter()
            st_s, m_s = make_chunk_fn(static)(jax.vmap(static.init)(keys[:1]), data_for(1), epoch_keys(keys[:1], 0, 2))
            np.testing.assert_allclose(m_g["reward_mean"][i], m_s["reward_mean"][0], atol=1e-5)
            for a, b in zip(jax.tree_util.tree_leaves(st_g.policy), jax.tree_util.tree_leaves(st_s.policy)):
                np.testing.assert_allclose(np.asarray(a[i]), np.asarray(b[0]), atol=1e-5, rtol=1e-5)
    # the two grid points really differ (penalty lowers the reward; parameters diverge)
    assert m_g["reward_mean"][1, 0] < m_g["reward_mean"][0, 0]
    assert not np.allclose(np.asarray(st_g.policy.actor["params"]["Dense_0"]["kernel"][0]),
                           np.asarray(st_g.policy.actor["params"]["Dense_0"]["kernel"][1]))


def test_reward_term_metrics_per_sample_over_valid_steps():
    """The spread of score and penalty over the valid model-rollout steps ([H, N]), their
    correlation, and the spread across rollouts of each term's sum, against numpy; the steps
    after a termination are left out (a version that counts them gives other numbers)."""
    rng = np.random.default_rng(0)
    H, N = 6, 40
    score = rng.uniform(0, 1, (H, N)).astype(np.float32)
    penalty = (0.5 - 0.3 * score + 0.1 * rng.normal(size=(H, N))).astype(np.float32)
    valid = np.ones((H, N), bool)
    valid[3:, :10] = False  # ten rollouts terminate after 3 steps
    valid[3:, :10] = False
    score[3:, :10] = 5.0  # garbage past the end must not count
    m = {k: float(v) for k, v in reward_term_metrics(jnp.asarray(score), jnp.asarray(penalty), jnp.asarray(valid)).items()}
    s, p = score[valid], penalty[valid]
    assert m["disc_score_mean"] == pytest.approx(s.mean(), rel=1e-5)
    assert m["disc_score_std"] == pytest.approx(s.std(), rel=1e-4)
    assert m["penalty_mean"] == pytest.approx(p.mean(), rel=1e-5)
    assert m["penalty_std"] == pytest.approx(p.std(), rel=1e-4)
    assert m["score_penalty_corr"] == pytest.approx(np.corrcoef(s, p)[0, 1], abs=1e-4)
    assert m["score_penalty_corr"] < -0.5  # built anti-correlated
    assert m["rollout_score_std"] == pytest.approx((score * valid).sum(0).std(), rel=1e-4)
    assert m["rollout_penalty_std"] == pytest.approx((penalty * valid).sum(0).std(), rel=1e-4)
    flat = reward_term_metrics(jnp.asarray(score), jnp.asarray(penalty), jnp.ones((H, N), bool))
    assert float(flat["disc_score_mean"]) > m["disc_score_mean"] + 0.5
    zero = reward_term_metrics(jnp.asarray(score), jnp.zeros((H, N)), jnp.asarray(valid))  # lambda 0: no NaN
    assert float(zero["score_penalty_corr"]) == 0.0 and float(zero["penalty_std"]) == 0.0


def test_each_lane_draws_its_own_start_mode_as_a_cell_of_that_mode_alone():
    """Lanes of several start-state modes in one vmapped call (``EpochData.start_box`` /
    ``start_shared_lo`` / ``start_shared_count``, pools from ``epoch_data.start_pools``) draw,
    lane for lane, the start states that a one-mode batch of that lane's mode draws with the
    static ``EpochConfig.start_states`` path and the pools a cell of that mode had before lanes
    could mix modes; and the modes draw from where they should."""
    from mboil_jax.method.algorithms import START_STATES
    from mboil_jax.method.lanes import pad_stack
    from mboil_jax.run.epoch_data import start_pools

    rng = np.random.default_rng(3)
    beh = rng.normal(size=(400, D)).astype(np.float32)
    beh_first = np.zeros(400, bool)
    beh_first[::40] = True  # 10 episodes
    owns = [rng.normal(size=(n, D)).astype(np.float32) + 5.0 for n in (30, 60)]
    own_first = [np.r_[True, np.zeros(n - 1, bool)] for n in (30, 60)]
    own_first[1][30] = True
    modes = list(START_STATES)  # one lane per mode: behaviour, expert, initial, arbitrary
    lane_owns = [owns[i % 2] for i in range(len(modes))]
    lane_first = [own_first[i % 2] for i in range(len(modes))]
    key = jax.random.PRNGKey(0)

    def data_of(pools, lanes):
        seed, count = pad_stack(pools["own"])
        dummy = jnp.zeros((lanes, 1))
        return EpochData(model=None, expert_obs=dummy, expert_act=dummy, expert_next_obs=dummy,
                         expert_count=jnp.zeros(lanes, jnp.int32), start_seed=seed, start_seed_count=count,
                         start_shared=jnp.asarray(pools["shared"]), box_lo=jnp.stack(pools["box_lo"]),
                         box_hi=jnp.stack(pools["box_hi"]), start_box=None, start_shared_lo=None, start_shared_count=None)

    def draw(algo, data):
        axes = EpochData(model=None, expert_obs=0, expert_act=0, expert_next_obs=0, expert_count=0, start_seed=0,
                         start_seed_count=0, start_shared=None, box_lo=0, box_hi=0, start_box=0, start_shared_lo=0,
                         start_shared_count=0)
        axes = axes.replace(**{k: None for k in ("start_box", "start_shared_lo", "start_shared_count")
                               if getattr(data, k) is None})
        return np.asarray(jax.vmap(algo.sample_start, in_axes=(axes, None))(data, key))

    mixed = start_pools(modes, beh, lane_owns, beh_first, lane_first)
    data = data_of(mixed, len(modes)).replace(
        start_box=jnp.asarray([m == "arbitrary" for m in modes]), start_shared_lo=jnp.asarray(mixed["shared_lo"]),
        start_shared_count=jnp.asarray(mixed["shared_count"]))
    algo = Algorithm2.__new__(Algorithm2)
    algo.cfg = EpochConfig(rollouts=500)
    lanes = draw(algo, data)
    for j, m in enumerate(modes):
        # a cell of mode m alone, as the trainer built it before lanes could mix modes
        shared, own_j = (beh[beh_first], lane_owns[j][lane_first[j]]) if m == "initial" else (beh, lane_owns[j])
        box = np.concatenate([shared, lane_owns[j]])
        alone = {"shared": shared, "own": [own_j], "box_lo": [jnp.asarray(box.min(0))], "box_hi": [jnp.asarray(box.max(0))]}
        static = Algorithm2.__new__(Algorithm2)
        static.cfg = EpochConfig(rollouts=500, start_states=m)
        np.testing.assert_array_equal(lanes[j], draw(static, data_of(alone, 1))[0], err_msg=m)
    own = lambda j: {r.tobytes() for r in lane_owns[j]}  # noqa: E731
    rows = lambda x: {r.tobytes() for r in x}  # noqa: E731
    assert rows(lanes[0]) <= rows(beh) | own(0) and rows(lanes[0]) & rows(beh) and rows(lanes[0]) & own(0)
    assert rows(lanes[1]) <= own(1)
    assert rows(lanes[2]) <= rows(beh[beh_first]) | rows(lane_owns[2][lane_first[2]])
    assert not rows(lanes[3]) & (rows(beh) | own(3))
    assert np.all(lanes[3] >= np.asarray(mixed["box_lo"][3])) and np.all(lanes[3] <= np.asarray(mixed["box_hi"][3]))
