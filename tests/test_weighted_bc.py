"""DWBC, DemoDICE and ISW-BC (``method/weighted_bc.py``): losses against hand computation,
DemoDICE's weights against their closed form on a one-state problem, seed-vmap equivalence."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mboil_jax.data.schema import Dataset
from mboil_jax.method import weighted_bc as W
from mboil_jax.method.ppo import ActorCritic, PolicyConfig

D, A = 3, 2


def dataset(rng, n, episodes, act_shift=0.0):
    obs = rng.normal(size=(n, D)).astype(np.float32)
    ep = np.repeat(np.arange(episodes), n // episodes).astype(np.int32)
    return Dataset(observations=obs, actions=np.tanh(rng.normal(size=(n, A)) + act_shift).astype(np.float32),
                   next_observations=(obs + 0.1).astype(np.float32), rewards=np.zeros(n, np.float32),
                   terminals=np.zeros(n, bool), timeouts=np.zeros(n, bool), episode=ep,
                   qpos=np.zeros((n, 2)), qvel=np.zeros((n, 2)))


def setup(method, batch=8):
    rng = np.random.default_rng(0)
    exp, supp = dataset(rng, 20, 2, 1.0), dataset(rng, 60, 6)
    ac = ActorCritic(D, A, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,), std_init=0.3))
    wbc = W.WeightedBC(ac, dataclasses.replace(W.METHODS[method], batch=batch, hidden=(8,)))
    data = W.one_lane(W.lane_data([exp], supp))
    state = wbc.init(jax.random.PRNGKey(1), data)
    return wbc, data, state, wbc.sample(data, jax.random.PRNGKey(2))


def np_logp(wbc, nets, obs, act):
    mean, std = (np.asarray(x, np.float64) for x in wbc.ac.dist(nets.policy, obs))
    act = np.clip(np.asarray(act, np.float64), -W.EXPERT_ACTION_CLIP, W.EXPERT_ACTION_CLIP)
    return -0.5 * ((act - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)


def sig(x):
    return 1 / (1 + np.exp(-x))


def test_sample_draws_expert_rows_within_count_and_union_from_both_sources():
    wbc, data, _, _ = setup("iswbc", batch=4000)
    s = wbc.sample(data, jax.random.PRNGKey(0))
    e_rows = {tuple(r) for r in np.asarray(data.expert_obs).round(5)}
    assert {tuple(r) for r in np.asarray(s.e_obs).round(5)} <= e_rows
    from_e = np.mean([tuple(r) in e_rows for r in np.asarray(s.u_obs).round(5)])
    assert from_e == pytest.approx(20 / 80, abs=0.03)  # 20 expert + 60 supplementary rows in the union


def test_dwbc_loss_by_hand():
    wbc, data, st, s = setup("dwbc")
    nets = st.nets
    total, m = wbc.dwbc_loss(nets, data, s)
    cfg = wbc.cfg
    lp_e, lp_o = np_logp(wbc, nets, s.e_obs, s.e_act), np_logp(wbc, nets, s.u_obs, s.u_act)
    xe = np.concatenate([(np.asarray(s.e_obs) - data.obs_mean) / data.obs_std, s.e_act, lp_e], -1)
    xo = np.concatenate([(np.asarray(s.u_obs) - data.obs_mean) / data.obs_std, s.u_act, lp_o], -1)
    d_e = np.clip(sig(np.asarray(wbc.logit(nets.disc, jnp.asarray(xe, jnp.float32)), np.float64)), 0.1, 0.9)
    d_o = np.clip(sig(np.asarray(wbc.logit(nets.disc, jnp.asarray(xo, jnp.float32)), np.float64)), 0.1, 0.9)
    d_loss = -np.mean(np.log(d_e)) - np.mean(np.log(1 - d_o))
    do = np.where(d_o < 0.5, 0.0, d_o)
    ne, no = -lp_e.sum(-1), -lp_o.sum(-1)
    pi = cfg.alpha * ne.mean() - np.mean(ne * (cfg.eta / (d_e * (1 - d_e)) + 1)) + np.mean(no * (1 / (1 - do) - 1))
    assert float(m["disc_loss"]) == pytest.approx(d_loss, rel=1e-4)
    assert float(m["policy_loss"]) == pytest.approx(pi, rel=1e-4)
    assert float(total) == pytest.approx(d_loss + pi, rel=1e-4)


def test_iswbc_weights_and_loss_by_hand():
    wbc, data, st, s = setup("iswbc")
    nets = st.nets
    _, m = wbc.iswbc_loss(nets, data, s)
    cu = np.asarray(wbc.logit(nets.disc, wbc.disc_in(data, s.u_obs, s.u_act)), np.float64)
    w = 1 / (1 / (sig(cu) + 1e-3) - 1 + 1e-3)
    pi = np.mean(w * -np_logp(wbc, nets, s.u_obs, s.u_act).sum(-1))
    assert float(m["policy_loss"]) == pytest.approx(pi, rel=1e-4)
    assert float(m["weight_union"]) == pytest.approx(w.mean(), rel=1e-4)


def test_demodice_nu_and_policy_losses_by_hand():
    wbc, data, st, s = setup("demodice")
    nets, cfg = st.nets, wbc.cfg
    _, m = wbc.demodice_loss(nets, data, s)
    cu = np.asarray(wbc.logit(nets.disc, wbc.disc_in(data, s.u_obs, s.u_act)), np.float64)
    r = -np.log(1 / (sig(cu) + 1e-3) - 1 + 1e-3)
    nu = lambda o: np.asarray(wbc.nu_net.apply(nets.nu, (o - data.obs_mean) / data.obs_std)[..., 0], np.float64)  # noqa: E731
    adv = r + cfg.gamma * nu(s.u_next) - nu(s.u_obs)
    z = np.concatenate([s.u_obs, s.mix * s.e_obs + (1 - s.mix) * s.u_obs, s.mix * s.e_next + (1 - s.mix) * s.u_next])
    eps = 1e-3  # central differences for the gradient penalty
    g = np.stack([(nu(z + eps * np.eye(D)[i]) - nu(z - eps * np.eye(D)[i])) / (2 * eps) for i in range(D)], -1)
    lse = np.log(np.sum(np.exp(adv / (1 + cfg.alpha))))
    nu_loss = (1 + cfg.alpha) * lse + (1 - cfg.gamma) * nu(s.s0).mean() + cfg.nu_gp * np.mean(np.sum(g ** 2, -1))
    w = np.exp(adv / (1 + cfg.alpha))
    w /= w.mean()
    pi = np.mean(w * -np_logp(wbc, nets, s.u_obs, s.u_act).sum(-1))
    assert float(m["nu_loss"]) == pytest.approx(nu_loss, rel=1e-3)
    assert float(m["policy_loss"]) == pytest.approx(pi, rel=1e-4)
    assert float(m["weight_max"]) == pytest.approx(w.max(), rel=1e-4)


def test_demodice_weights_match_closed_form_on_one_state():
    """One state, two actions, gamma 0 and alpha 0: DemoDICE's optimum is w(a) = d_E(a) / d_U(a)
    (normalised), so with the expert taking action A 90% of the time and the union 50% the
    weights of A-samples over B-samples must approach (0.9 / p_A) / (0.1 / p_B) where
    p = the union's share (the expert rows are part of the union)."""
    rng = np.random.default_rng(3)
    n_e, n_s = 400, 1600
    a_e = np.where(rng.random(n_e) < 0.9, 0.5, -0.5)
    a_s = np.where(rng.random(n_s) < 0.5, 0.5, -0.5)

    def ds(a):
        n = len(a)
        return Dataset(observations=np.zeros((n, 1), np.float32), actions=a[:, None].astype(np.float32),
                       next_observations=np.zeros((n, 1), np.float32), rewards=np.zeros(n, np.float32),
                       terminals=np.zeros(n, bool), timeouts=np.zeros(n, bool), episode=np.zeros(n, np.int32),
                       qpos=np.zeros((n, 1)), qvel=np.zeros((n, 1)))

    ac = ActorCritic(1, 1, PolicyConfig(actor_hidden=(8,), std_init=0.3))
    cfg = dataclasses.replace(W.METHODS["demodice"], alpha=0.0, gamma=0.0, disc_gp=0.0, nu_gp=0.0, steps=1500,
                              batch=256, lr=3e-3, hidden=(16,))
    wbc = W.WeightedBC(ac, cfg)
    data = W.one_lane(W.lane_data([ds(a_e)], ds(a_s)))
    state = wbc.init(jax.random.PRNGKey(0), data)
    state, _ = jax.jit(lambda st: jax.lax.scan(lambda c, k: wbc.update(c, data, k), st,
                                               jax.random.split(jax.random.PRNGKey(1), cfg.steps)))(state)
    c = wbc.logit(state.nets.disc, wbc.disc_in(data, jnp.zeros((2, 1)), jnp.asarray([[0.5], [-0.5]])))
    w = np.exp(-np.asarray(wbc.g_of_logit(c), np.float64))  # gamma 0: A = r - nu(s), nu(s) cancels in the ratio
    pa_u = (np.sum(a_e > 0) + np.sum(a_s > 0)) / (n_e + n_s)
    pa_e = np.mean(a_e > 0)
    expected = (pa_e / pa_u) / ((1 - pa_e) / (1 - pa_u))
    assert w[0] / w[1] == pytest.approx(expected, rel=0.2), (w, expected)


@pytest.mark.parametrize("method", sorted(W.METHODS))
def test_vmapped_seed_equals_single_run(method):
    rng = np.random.default_rng(0)
    exp1, exp2, supp = dataset(rng, 20, 2, 1.0), dataset(rng, 10, 1, 1.0), dataset(rng, 60, 6)
    ac = ActorCritic(D, A, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,), std_init=0.3))
    both, _ = W.train_seeds(ac, method, [exp1, exp2], [0, 1], supp, 30)
    one, _ = W.train_seeds(ac, method, [exp2], [1], supp, 30)
    for a, b in zip(jax.tree_util.tree_leaves(both), jax.tree_util.tree_leaves(one)):
        np.testing.assert_allclose(np.asarray(a)[1], np.asarray(b)[0], rtol=1e-5, atol=1e-6)
