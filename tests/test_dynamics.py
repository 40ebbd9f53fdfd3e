"""Dynamics ensemble: recovery of a linear-Gaussian system, NLL reference, uncertainty,
rollout shapes and termination/truncation."""

import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mboil_jax.envs import get_task
from mboil_jax.method.dynamics import Dynamics, DynamicsConfig, Transitions, gaussian_nll

OBS, ACT, NOISE = 4, 2, 0.05


def linear_system(n, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    a_mat = np.eye(OBS) + 0.1 * np.random.default_rng(99).normal(size=(OBS, OBS))
    b_mat = 0.3 * np.random.default_rng(98).normal(size=(ACT, OBS))
    s = rng.normal(size=(n, OBS)) * scale
    a = rng.uniform(-1, 1, size=(n, ACT))
    s2 = s @ a_mat.T + a @ b_mat + NOISE * rng.normal(size=(n, OBS))
    return Transitions(s.astype(np.float32), a.astype(np.float32), s2.astype(np.float32)), (a_mat, b_mat)


@pytest.fixture(scope="module")
def fitted():
    data, mats = linear_system(20000, 0)
    cfg = DynamicsConfig(num_members=3, num_elites=2, hidden=(64, 64), weight_decay=(0.0, 0.0, 0.0),
                         max_epochs=60, patience=8)
    dyn = Dynamics(OBS, ACT, cfg)
    model, info = dyn.fit(data, jax.random.PRNGKey(0), progress=False)
    return dyn, model, info, mats


def test_recovers_mean_and_calibrated_variance(fitted):
    dyn, model, info, (a_mat, b_mat) = fitted
    test, _ = linear_system(4000, 1)
    pred = dyn.predict(model, jnp.asarray(test.obs), jnp.asarray(test.actions))
    mean_next = test.obs + np.asarray(pred.mean).mean(0)
    mse = np.mean((mean_next - test.next_obs) ** 2)
    assert mse <= 1.2 * NOISE**2, (mse, NOISE**2)
    var = np.asarray(pred.std).mean(0) ** 2
    assert np.all(np.abs(var.mean(0) / NOISE**2 - 1.0) <= 0.2), var.mean(0) / NOISE**2


def test_gaussian_nll_matches_numpy_reference():
    rng = np.random.default_rng(0)
    mean, logvar, y = (rng.normal(size=(5, 3)) for _ in range(3))
    ref = np.mean(0.5 * ((y - mean) ** 2 / np.exp(logvar) + logvar + np.log(2 * np.pi)))
    got = gaussian_nll(jnp.asarray(mean), jnp.asarray(logvar), jnp.asarray(y))
    assert abs(float(got) - ref) <= 1e-5
    # a hand-computed point: mean 0, logvar 0, y 1 -> 0.5 * (1 + log 2 pi)
    one = gaussian_nll(jnp.zeros(1), jnp.zeros(1), jnp.ones(1))
    assert abs(float(one) - 0.5 * (1 + math.log(2 * math.pi))) <= 1e-6


def test_uncertainty_larger_far_from_data(fitted):
    """Epistemic disagreement grows off the data. (The aleatoric estimate need not: on this
    homoscedastic system nothing ties the extrapolated variance to distance; the README's
    design section says so.)"""
    dyn, model, _, _ = fitted
    near, _ = linear_system(500, 2)
    far, _ = linear_system(500, 3, scale=8.0)
    for kind in ("disagreement",):
        u_near = dyn.uncertainty(dyn.predict(model, near.obs, near.actions), kind)
        u_far = dyn.uncertainty(dyn.predict(model, far.obs, far.actions), kind)
        assert float(jnp.median(u_far)) > 2.0 * float(jnp.median(u_near)), kind


def test_log_variance_within_learned_bounds(fitted):
    dyn, model, _, _ = fitted
    far, _ = linear_system(200, 4, scale=50.0)
    x = (jnp.concatenate([far.obs, far.actions], -1) - model.norm.in_mean) / model.norm.in_std
    _, logvar = dyn.apply_members(model.params, x)
    p = model.params["params"]
    assert jnp.all(logvar <= p["max_logvar"][:, None, :] + 1e-5)
    assert jnp.all(logvar >= p["min_logvar"][:, None, :] - 1e-5)


def test_elites_are_best_holdout_members(fitted):
    _, model, info, _ = fitted
    order = np.argsort(np.asarray(model.holdout_mse))
    assert list(np.asarray(model.elites)) == list(order[:2])
    assert info["epochs"] >= 1 and info["history"][-1]["holdout_mse"] > 0


def test_rollout_shapes_termination_and_truncation():
    task = get_task("hopper")
    obs_dim, act_dim = 11, 3
    dyn = Dynamics(obs_dim, act_dim, DynamicsConfig(num_members=3, num_elites=2, hidden=(16,),
                                                     weight_decay=(0.0, 0.0)), task=task)
    rng = np.random.default_rng(0)
    s = rng.normal(size=(600, obs_dim)).astype(np.float32) * 0.1
    s[:, 0] += 1.25  # healthy height
    data = Transitions(s, rng.uniform(-1, 1, (600, act_dim)).astype(np.float32), s + 0.01)
    dyn_cfg = dyn.config
    model, _ = Dynamics(obs_dim, act_dim, dataclass_replace(dyn_cfg, max_epochs=2), task).fit(data, jax.random.PRNGKey(0), progress=False)

    def policy(params, obs, key):
        return jnp.zeros((obs.shape[0], act_dim)), {"logp": jnp.zeros(obs.shape[0])}

    start = jnp.asarray(s[:8]).at[:4, 0].set(0.72)  # four start just above the 0.7 height bound
    out = jax.jit(dyn.rollout, static_argnums=(1, 4))(model, policy, None, start, 5, jax.random.PRNGKey(1))
    assert out.obs.shape == (5, 8, obs_dim) and out.actions.shape == (5, 8, act_dim)
    assert out.uncertainty.shape == (5, 8) and out.policy_aux["logp"].shape == (5, 8)
    # each step starts where the previous one ended (the trainer's critic relies on it)
    np.testing.assert_array_equal(np.asarray(out.obs[1:]), np.asarray(out.next_obs[:-1]))
    np.testing.assert_array_equal(np.asarray(out.obs[0]), np.asarray(start))
    term, valid, trunc = map(np.asarray, (out.terminated, out.valid, out.truncated))
    # a rollout terminates at most once, is invalid after, and is truncated at H only if alive
    assert np.all(term.sum(0) <= 1)
    for n in range(8):
        if term[:, n].any():
            t = int(np.argmax(term[:, n]))
            assert valid[: t + 1, n].all() and not valid[t + 1 :, n].any() and not trunc[:, n].any()
        else:
            assert valid[:, n].all() and trunc[-1, n] and not trunc[:-1, n].any()
    # termination matches the task rule on the predicted states
    pred_term = np.asarray(jax.vmap(lambda o: jnp.logical_not(jnp.logical_and(o[:, 0] > 0.7, jnp.abs(o[:, 1]) < 0.2)))(out.next_obs))
    assert np.all(term <= pred_term)
    assert term.any()  # the starts near the height bound fall: the rule was exercised

    # --no-model-terminate (the authors' fixed-horizon rollouts): the same rollout runs to H
    from mboil_jax.run.config import TrainConfig
    from mboil_jax.run.lane_models import dynamics_config

    assert dynamics_config(TrainConfig(model_terminate=False)).terminate is False
    assert dynamics_config(TrainConfig()).terminate is True
    free = Dynamics(obs_dim, act_dim, dataclass_replace(dyn_cfg, terminate=False), task)
    out_free = jax.jit(free.rollout, static_argnums=(1, 4))(model, policy, None, start, 5, jax.random.PRNGKey(1))
    assert not np.asarray(out_free.terminated).any() and np.asarray(out_free.valid).all()
    assert np.asarray(out_free.truncated)[-1].all()
    # the first step (before any termination) is the same prediction either way
    np.testing.assert_allclose(np.asarray(out_free.next_obs[0]), np.asarray(out.next_obs[0]), rtol=1e-6)


def dataclass_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_fast_activations_match_reference():
    from mboil_jax.method.networks import swish

    x = jnp.linspace(-60.0, 60.0, 200001)
    # float32 level: two ulps of |x| where swish is large (one ulp at x = 60 is 3.8e-6), and
    # 2e-6 in the negative tail, where 1 + tanh(x / 2) underflows to 0 and swish is about -1e-6
    np.testing.assert_allclose(np.asarray(swish(x)), np.asarray(jax.nn.swish(x)), rtol=3e-7, atol=2e-6)
    g = jax.grad(lambda v: jnp.sum(swish(v)))(jnp.asarray([-1e4, -100.0, 0.0, 3.0, 1e4]))
    assert bool(jnp.all(jnp.isfinite(g)))
    np.testing.assert_allclose(np.asarray(jax.grad(lambda v: jnp.sum(swish(v)))(x[::1000])),
                               np.asarray(jax.grad(lambda v: jnp.sum(jax.nn.swish(v)))(x[::1000])), atol=1e-5)


def test_partial_epochs_sample_rows_and_still_learn():
    data, _ = linear_system(20000, 5)
    cfg = DynamicsConfig(num_members=2, num_elites=1, hidden=(32,), weight_decay=(0.0, 0.0), max_epochs=6,
                         steps_per_epoch=20, patience=100)
    _, info = Dynamics(OBS, ACT, cfg).fit(data, jax.random.PRNGKey(1), progress=False)
    h = [r["holdout_mse"] for r in info["history"]]
    assert info["grad_steps"] == 120 and h[-1] < h[0]


def test_min_steps_per_epoch_lengthens_a_small_datasets_epochs_only():
    """One pass over 600 transitions (540 train) at batch 256 is 2 steps: with
    min_steps_per_epoch 15 every epoch takes 15; a larger dataset's pass is unchanged;
    an explicit steps_per_epoch wins."""
    small, _ = linear_system(600, 5)
    big, _ = linear_system(12000, 5)
    base = DynamicsConfig(num_members=2, num_elites=1, hidden=(16,), weight_decay=(0.0, 0.0), max_epochs=3,
                          patience=100, min_steps_per_epoch=15)
    _, info = Dynamics(OBS, ACT, base).fit(small, jax.random.PRNGKey(1), progress=False)
    assert info["epochs"] == 3 and info["grad_steps"] == 3 * 15
    _, info = Dynamics(OBS, ACT, base).fit(big, jax.random.PRNGKey(1), progress=False)
    assert info["grad_steps"] == 3 * ((12000 - 1200) // 256)
    _, info = Dynamics(OBS, ACT, dataclass_replace(base, steps_per_epoch=4)).fit(small, jax.random.PRNGKey(1),
                                                                                  progress=False)
    assert info["grad_steps"] == 3 * 4
    _, info = Dynamics(OBS, ACT, dataclass_replace(base, min_steps_per_epoch=0)).fit(small, jax.random.PRNGKey(1),
                                                                                      progress=False)
    assert info["grad_steps"] == 3 * 2


def test_finetune_starts_from_the_given_model_and_improves_on_new_data(fitted):
    """``fit(init=model)`` keeps the model's normaliser, starts from its parameters (so its
    holdout loss can only go down from the initial model's) and adapts to data outside the
    initial fit's support."""
    dyn, model, _, _ = fitted
    far, _ = linear_system(20000, 5, scale=3.0)  # states the initial fit has barely seen
    tuned, info = dyn.fit(far, jax.random.PRNGKey(1), progress=False, init=model, max_epochs=5)
    assert info["epochs"] <= 5
    for a, b in zip(jax.tree_util.tree_leaves(tuned.norm), jax.tree_util.tree_leaves(model.norm)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    test, _ = linear_system(4000, 6, scale=3.0)

    def mse(m):
        pred = dyn.predict(m, jnp.asarray(test.obs), jnp.asarray(test.actions))
        return float(np.mean((test.obs + np.asarray(pred.mean).mean(0) - test.next_obs) ** 2))

    assert mse(tuned) < mse(model)


def test_reference_uncertainty_is_the_noise_norm_on_the_data(fitted):
    """On the linear-Gaussian system every member's std is NOISE per dimension, so the
    aleatoric U on the data is NOISE * sqrt(OBS) (max over elites: a little above), and
    the reference is exactly the mean of U over the drawn rows."""
    dyn, model, _, _ = fitted
    data, _ = linear_system(3000, 4)
    stats = dyn.reference_uncertainty(model, data.obs, data.actions, n=1000, seed=3)
    ref = stats["mean"]
    assert abs(ref / (NOISE * math.sqrt(OBS)) - 1.0) <= 0.2, ref
    idx = np.sort(np.random.default_rng(3).choice(3000, 1000, replace=False))
    pred = dyn.predict(model, jnp.asarray(data.obs[idx]), jnp.asarray(data.actions[idx]))
    by_hand = np.mean(np.max(np.linalg.norm(np.asarray(pred.std), axis=-1), axis=0))
    assert abs(ref - by_hand) <= 1e-6 * by_hand
    per_row = np.max(np.linalg.norm(np.asarray(pred.std), axis=-1), axis=0)
    assert abs(stats["p90"] - np.percentile(per_row, 90)) <= 1e-5 * stats["p90"]
    assert stats["p10"] <= stats["p50"] <= stats["p90"]
    assert dyn.reference_uncertainty(model, data.obs[:50], data.actions[:50], n=1000)["mean"] > 0  # n > rows: all rows


def test_model_cache_save_is_atomic_and_tolerates_a_concurrent_writer(tmp_path, monkeypatch):
    """A fit is saved beside its cache path and renamed into place, its info file last; the
    second call loads it; the fit's snapshots are gone. If another run saves the same fit
    while this one is fitting, its files stay untouched (no temporary directory is left) and
    this run uses its own fit."""
    from mboil_jax.data.schema import Dataset
    from mboil_jax.run import checkpoint, lane_models, model_cache

    data, _ = linear_system(600, 7)
    ds = Dataset(observations=data.obs, actions=data.actions, next_observations=data.next_obs,
                 rewards=np.zeros(600, np.float32), terminals=np.zeros(600, bool),
                 timeouts=np.zeros(600, bool), episode=np.zeros(600, np.int32))
    cfg = DynamicsConfig(num_members=2, num_elites=1, hidden=(8,), weight_decay=(0.0, 0.0), max_epochs=2,
                         patience=100)
    dyn = Dynamics(OBS, ACT, cfg)
    monkeypatch.setattr(model_cache.PartialFit, "EVERY_S", 0.0)  # a snapshot after every epoch, cleared at the end
    model, info = lane_models.fit_or_load_model(dyn, ds, 0, str(tmp_path / "a"), False, log=lambda m: None)
    saved = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert saved == [f"model_{info['tag']}", f"model_{info['tag']}.json", f"model_{info['tag']}.lock"]
    logs = []
    again, info2 = lane_models.fit_or_load_model(dyn, ds, 0, str(tmp_path / "a"), False, log=logs.append)
    assert logs and logs[0].startswith("loaded cached") and info2["tag"] == info["tag"]
    np.testing.assert_array_equal(np.asarray(again.elites), np.asarray(model.elites))

    monkeypatch.setattr(model_cache.PartialFit, "EVERY_S", 60.0)  # below, only the model's own save
    real_save = checkpoint.save_tree
    def save_while_another_run_saves_first(path, tree):  # noqa: E306
        real_save(path, tree)
        other = path.split(".tmp-")[0]
        os.makedirs(other)
        open(os.path.join(other, "theirs"), "w").close()
    monkeypatch.setattr(checkpoint, "save_tree", save_while_another_run_saves_first)
    logs = []
    _, info3 = lane_models.fit_or_load_model(dyn, ds, 0, str(tmp_path / "b"), False, log=logs.append)
    left = sorted(p.name for p in (tmp_path / "b").iterdir() if not p.name.endswith(".lock"))
    assert left == [f"model_{info3['tag']}"]  # theirs kept, no .tmp-*, no info file of ours over theirs
    assert os.listdir(tmp_path / "b" / left[0]) == ["theirs"]
    assert any("saved by another run" in m for m in logs)


def test_runs_sharing_a_cache_fit_a_model_once(tmp_path):
    """Two runs (threads here; processes hold the same ``flock``) that need the same fit, and
    two that need the same fine-tune lanes, at once: one fits, the other waits for it and
    loads its model (equal parameters), saying it waited. A fit that fails releases the lock:
    the run waiting on it fits the model itself."""
    import threading
    import time

    from mboil_jax.data.schema import Dataset
    from mboil_jax.run import model_cache

    def rows(n, seed):
        data, _ = linear_system(n, seed)
        return Dataset(observations=data.obs, actions=data.actions, next_observations=data.next_obs,
                       rewards=np.zeros(n, np.float32), terminals=np.zeros(n, bool), timeouts=np.zeros(n, bool),
                       episode=np.zeros(n, np.int32))

    ds = rows(600, 7)
    cfg = DynamicsConfig(num_members=2, num_elites=1, hidden=(8,), weight_decay=(0.0, 0.0), max_epochs=2,
                         patience=100)
    dyn = Dynamics(OBS, ACT, cfg)
    calls, fails = [], []
    real_fit, real_lanes = dyn.fit, dyn.fit_lanes

    def slow(real):
        def fit(*a, **kw):
            calls.append(real.__name__)
            time.sleep(1.0)  # the other run reaches the lock meanwhile
            if fails:
                fails.pop()
                raise RuntimeError("this fit failed")
            return real(*a, **kw)
        return fit

    dyn.fit, dyn.fit_lanes = slow(real_fit), slow(real_lanes)

    def together(fn):
        out, logs, errors = [None, None], [[], []], []
        def run(i):  # noqa: E306
            try:
                out[i] = fn(logs[i].append)
            except RuntimeError as e:
                errors.append(e)
        threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
        for t in threads:
            t.start()
            time.sleep(0.3)
        for t in threads:
            t.join()
        return out, logs, errors

    cache = str(tmp_path / "cache")
    out, logs, errors = together(lambda log: model_cache.fit_or_load(dyn, ds, 0, cache, False, log=log))
    assert calls == ["fit"] and not errors
    assert any("waiting for it" in m for m in logs[1]) and any(m.startswith("loaded cached") for m in logs[1])
    for a, b in zip(jax.tree_util.tree_leaves(out[0][0]), jax.tree_util.tree_leaves(out[1][0])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    base, info = out[0]

    calls.clear()
    subsets = [rows(50, 8), rows(50, 9)]
    lanes = lambda log: model_cache.finetune_or_load_lanes(dyn, ds, subsets, 0, cache, base, info["tag"], 1,  # noqa: E731
                                                            False, log=log)
    out, logs, errors = together(lanes)
    assert calls == ["fit_lanes"] and not errors and any("waiting for it" in m for m in logs[1])
    assert [o[1]["tag"] for o in out[0]] == [o[1]["tag"] for o in out[1]]

    calls.clear()
    fails.append(True)  # the first run's fit of a new model fails; the waiting run fits it
    out, logs, errors = together(lambda log: model_cache.fit_or_load(dyn, ds, 1, cache, False, log=log))
    assert calls == ["fit", "fit"] and len(errors) == 1 and out[1] is not None and out[0] is None


class Killed(Exception):
    """The process running a fit dies (raised right after a snapshot)."""


def snapshots(path, dies_after=None, log=lambda m: None):
    """A ``PartialFit`` writing after every epoch that counts its epochs (``.epochs``) and,
    with ``dies_after(history)``, raises ``Killed`` right after the snapshot it accepts."""
    from mboil_jax.run.model_cache import PartialFit

    class Snapshots(PartialFit):
        epochs = 0

        def save(self, carry, history):
            self.epochs += 1
            super().save(carry, history)
            if dies_after is not None and dies_after(history):
                raise Killed

    return Snapshots(path, every_s=0.0, log=log)


def test_a_fit_cut_off_midway_resumes_to_the_uninterrupted_fit(tmp_path):
    """Dynamics.fit with run.model_cache.PartialFit snapshots: a fit killed after epoch 3 (the
    process dies right after the snapshot) resumes from it in a new call and ends with the
    uninterrupted fit's parameters, elites, history and early-stopping epoch; a snapshot
    from another model's shapes is ignored (the fit starts afresh); fit_or_load leaves no
    snapshot behind. The snapshots say which machine ran which epochs (``segments``), also
    for a snapshot written before they were recorded, and fit_or_load's record carries them."""
    import json

    from mboil_jax.run.model_cache import PartialFit, fit_or_load
    from mboil_jax.util.provenance import device_name

    data, _ = linear_system(2000, 3)
    cfg = DynamicsConfig(num_members=2, num_elites=1, hidden=(16,), weight_decay=(0.0, 0.0), max_epochs=20,
                         patience=1, improvement=0.1, lr=1e-2)
    dyn = Dynamics(OBS, ACT, cfg)
    whole, info = dyn.fit(data, jax.random.PRNGKey(4), progress=False)
    assert 3 < info["epochs"] < 20 and info["stop"] == "early_stopping"  # cut off before it stopped

    path = str(tmp_path / "model_x.partial")
    with pytest.raises(Killed):
        dyn.fit(data, jax.random.PRNGKey(4), progress=False, snapshots=snapshots(path, lambda h: len(h) == 3))
    logs = []
    snaps = snapshots(path, log=logs.append)
    resumed, info_r = dyn.fit(data, jax.random.PRNGKey(4), progress=False, snapshots=snaps)
    assert any("after epoch 3" in m for m in logs) and snaps.epochs == info["epochs"] - 3  # trained the rest only
    assert info_r["history"] == info["history"] and info_r["stop"] == info["stop"]
    for a, b in zip(jax.tree_util.tree_leaves(resumed), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    segments = snaps.segments()
    assert [g["epochs"] for g in segments] == [[0, 3], [3, info["epochs"]]]
    assert {g["device"] for g in segments} == {device_name()} and all(g["wall_s"] >= 0 for g in segments)

    path = str(tmp_path / "model_y.partial")
    with pytest.raises(Killed):  # a snapshot as written before segments were recorded
        dyn.fit(data, jax.random.PRNGKey(4), progress=False, snapshots=snapshots(path, lambda h: len(h) == 2))
    with open(path + ".json") as f:
        saved = json.load(f)
    assert [g["epochs"] for g in saved["segments"]] == [[0, 2]]
    with open(path + ".json", "w") as f:
        json.dump({"history": saved["history"]}, f)
    snaps = snapshots(path)
    dyn.fit(data, jax.random.PRNGKey(4), progress=False, snapshots=snaps)
    assert snaps.segments()[0] == {"epochs": [0, 2], "device": "not recorded"}
    assert snaps.segments()[1]["epochs"] == [2, info["epochs"]]

    class Rows:  # what fit_or_load reads of a Dataset
        observations, actions, next_observations = data

        @staticmethod
        def checksum():
            return "linear_system(2000, 3)"

    _, info_c = fit_or_load(dyn, Rows, 4, str(tmp_path / "cache"), progress=False, log=lambda m: None)
    assert [g["epochs"] for g in info_c["fit_segments"]] == [[0, info["epochs"]]]
    assert info_c["history"] == info["history"] and not [n for n in os.listdir(tmp_path / "cache") if "partial" in n]

    other = Dynamics(OBS, ACT, dataclasses.replace(cfg, hidden=(8,)))  # the snapshot on disk has hidden 16
    logs = []
    _, info_o = other.fit(data, jax.random.PRNGKey(4), progress=False, snapshots=PartialFit(path, log=logs.append))
    assert any("fitting afresh" in m for m in logs) and not os.path.exists(path)
    assert info_o["history"][0]["epoch"] == 0


def test_fine_tunes_as_lanes_equal_the_fine_tunes_one_by_one(tmp_path):
    """Dynamics.fit_lanes: lane l computes fit(concat(shared, own_l), key, init=base) (the same
    split, minibatches and early stopping; subsets of different sizes, so the lanes' step
    counts differ and the shorter ones are masked). Cut off after its first epochs and resumed
    from its PartialFit snapshot, it ends with the uninterrupted lanes' models and histories."""
    shared, _ = linear_system(3000, 0)
    owns = [linear_system(100, 5, scale=2.0)[0], linear_system(260, 6, scale=3.0)[0]]
    cfg = DynamicsConfig(num_members=3, num_elites=2, hidden=(32, 32), weight_decay=(0.0, 0.0, 0.0), max_epochs=3,
                         patience=0, improvement=0.2)  # a strict bar: the lanes stop early, at different epochs
    dyn = Dynamics(OBS, ACT, cfg)
    base, _ = dyn.fit(shared, jax.random.PRNGKey(0), progress=False)
    cat = lambda a, b: Transitions(*(np.concatenate([x, y]) for x, y in zip(a, b)))  # noqa: E731
    one_by_one = [dyn.fit(cat(shared, o), jax.random.PRNGKey(1), progress=False, init=base, max_epochs=10) for o in owns]
    lanes = dyn.fit_lanes(shared, owns, [jax.random.PRNGKey(1)] * 2, base, max_epochs=10, progress=False)
    for (m1, i1), (m2, i2) in zip(one_by_one, lanes):
        for a, b in zip(jax.tree_util.tree_leaves(m1.params), jax.tree_util.tree_leaves(m2.params)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-6)
        np.testing.assert_array_equal(np.asarray(m1.elites), np.asarray(m2.elites))
        np.testing.assert_allclose(np.asarray(m1.holdout_mse), np.asarray(m2.holdout_mse), rtol=1e-5)
        assert (i1["epochs"], i1["stop"], i1["n_train"], i1["grad_steps"]) == (i2["epochs"], i2["stop"], i2["n_train"],
                                                                               i2["grad_steps"])
        np.testing.assert_array_equal(np.asarray(m1.norm.in_mean), np.asarray(m2.norm.in_mean))
    assert lanes[0][1]["n_train"] != lanes[1][1]["n_train"]
    assert lanes[0][1]["epochs"] != lanes[1][1]["epochs"] and {i["stop"] for _, i in lanes} == {"early_stopping"}

    cut = min(i["epochs"] for _, i in lanes)  # one lane has stopped, the other goes on
    path = str(tmp_path / "lanes_x.partial")
    with pytest.raises(Killed):
        dyn.fit_lanes(shared, owns, [jax.random.PRNGKey(1)] * 2, base, max_epochs=10, progress=False,
                      snapshots=snapshots(path, lambda h: len(h[1]) == cut))
    logs = []
    snaps = snapshots(path, log=logs.append)
    resumed = dyn.fit_lanes(shared, owns, [jax.random.PRNGKey(1)] * 2, base, max_epochs=10, progress=False,
                            snapshots=snaps)
    assert any(f"after epoch {cut}" in m for m in logs)
    assert snaps.epochs == max(i["epochs"] for _, i in lanes) - cut  # trained the rest only
    for (m1, i1), (m2, i2) in zip(lanes, resumed):
        for a, b in zip(jax.tree_util.tree_leaves(m1), jax.tree_util.tree_leaves(m2)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert (i1["history"], i1["stop"]) == (i2["history"], i2["stop"])


def test_stratified_fine_tunes_as_lanes_equal_the_fine_tunes_one_by_one():
    """With ``own_batch_frac`` the own rows get their share of every minibatch and their own
    holdout, in ``fit(..., own_rows=n)`` and in ``fit_lanes`` alike."""
    shared, _ = linear_system(3000, 0)
    owns = [linear_system(100, 5, scale=2.0)[0], linear_system(260, 6, scale=3.0)[0]]
    cfg = DynamicsConfig(num_members=3, num_elites=2, hidden=(32, 32), weight_decay=(0.0, 0.0, 0.0), max_epochs=3,
                         patience=0, improvement=0.2, own_batch_frac=0.25)
    dyn = Dynamics(OBS, ACT, cfg)
    base, _ = dyn.fit(shared, jax.random.PRNGKey(0), progress=False)
    cat = lambda a, b: Transitions(*(np.concatenate([x, y]) for x, y in zip(a, b)))  # noqa: E731
    one_by_one = [dyn.fit(cat(shared, o), jax.random.PRNGKey(1), progress=False, init=base, max_epochs=10,
                          own_rows=len(o.obs)) for o in owns]
    lanes = dyn.fit_lanes(shared, owns, [jax.random.PRNGKey(1)] * 2, base, max_epochs=10, progress=False)
    for (m1, i1), (m2, i2), o in zip(one_by_one, lanes, owns):
        for a, b in zip(jax.tree_util.tree_leaves(m1.params), jax.tree_util.tree_leaves(m2.params)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-6)
        np.testing.assert_allclose(np.asarray(m1.holdout_mse), np.asarray(m2.holdout_mse), rtol=1e-5)
        keys = ("epochs", "stop", "n_train", "grad_steps", "own_batch", "n_holdout_own")
        assert [i1[k] for k in keys] == [i2[k] for k in keys]
        assert i1["own_batch"] == 64 and i1["n_holdout_own"] == round(0.1 * len(o.obs))
    # the pooled fit (own_batch_frac 0) is today's: the same as fit(concat) without own_rows
    pooled = Dynamics(OBS, ACT, dataclasses.replace(cfg, own_batch_frac=0.0))
    m_a, _ = pooled.fit(cat(shared, owns[0]), jax.random.PRNGKey(1), progress=False, init=base, max_epochs=2)
    m_b, _ = pooled.fit(cat(shared, owns[0]), jax.random.PRNGKey(1), progress=False, init=base, max_epochs=2,
                        own_rows=len(owns[0].obs))
    for a, b in zip(jax.tree_util.tree_leaves(m_a.params), jax.tree_util.tree_leaves(m_b.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_own_batch_share_fits_the_own_region():
    """A fine-tune on 3,000 shared rows plus 60 own rows from a region the shared fit never
    saw (states around 4, where the dynamics add 1.0 to every state dimension): with a
    quarter of every minibatch from the own rows the model's error there falls well below the
    pooled fine-tune's (2% of a minibatch), for the same number of steps."""
    shared, (a_mat, b_mat) = linear_system(3000, 0)

    def own_region(n, seed):
        rng = np.random.default_rng(seed)
        s = 4.0 + rng.normal(size=(n, OBS))
        a = rng.uniform(-1, 1, size=(n, ACT))
        s2 = s @ a_mat.T + a @ b_mat + 1.0 + NOISE * rng.normal(size=(n, OBS))
        return Transitions(*(v.astype(np.float32) for v in (s, a, s2)))

    own, test = own_region(60, 7), own_region(2000, 8)
    cfg = DynamicsConfig(num_members=3, num_elites=2, hidden=(64, 64), weight_decay=(0.0, 0.0, 0.0), max_epochs=20,
                         patience=100, steps_per_epoch=50)
    base, _ = Dynamics(OBS, ACT, cfg).fit(shared, jax.random.PRNGKey(0), progress=False)
    cat = Transitions(*(np.concatenate([x, y]) for x, y in zip(shared, own)))
    err, first_holdout = {}, {}
    for frac in (0.0, 0.25):
        dyn = Dynamics(OBS, ACT, dataclasses.replace(cfg, own_batch_frac=frac))
        model, info = dyn.fit(cat, jax.random.PRNGKey(1), progress=False, init=base, max_epochs=10, own_rows=60)
        pred = dyn.predict(model, jnp.asarray(test.obs), jnp.asarray(test.actions))
        err[frac] = float(np.mean(np.linalg.norm(np.asarray(pred.mean.mean(0)) + test.obs - test.next_obs, axis=-1)))
        first_holdout[frac] = info["history"][0]["holdout_mse"]
    assert err[0.25] < 0.5 * err[0.0], err  # measured 0.30 vs 0.79
    # the pooled holdout (about 6 own rows in 306) hardly sees the own region's error; the stratified one does
    assert first_holdout[0.25] > 5 * first_holdout[0.0], first_holdout


def test_cosine_step_size_schedule_in_fit_and_fit_lanes():
    """``lr_schedule='cosine'``: the step size falls from ``lr`` to ``lr * lr_final_frac``
    over the fit's step budget (after a linear warm-up); a flat cosine (final fraction 1) is
    the constant fit bit for bit, a decaying one is not; and a cosine fine-tune as lanes
    equals the fine-tunes one by one (every lane on its own step budget)."""
    dyn = Dynamics(OBS, ACT, DynamicsConfig(lr_schedule="cosine", lr_final_frac=0.1, lr_warmup_steps=10))
    cos = lambda frac: 0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * frac))  # noqa: E731
    f = np.asarray(dyn.lr_factor(jnp.asarray([0, 9, 10, 500, 1000, 2000]), 1000))
    np.testing.assert_allclose(f, [0.1 * cos(0.0), cos(0.009), cos(0.01), 0.55, 0.1, 0.1], rtol=1e-6)
    shared, _ = linear_system(3000, 0)
    owns = [linear_system(100, 5, scale=2.0)[0], linear_system(260, 6, scale=3.0)[0]]
    base_cfg = DynamicsConfig(num_members=3, num_elites=2, hidden=(32, 32), weight_decay=(0.0, 0.0, 0.0),
                              max_epochs=4, patience=100)
    fits = {}
    for name, extra in (("constant", {}), ("flat", dict(lr_schedule="cosine", lr_final_frac=1.0)),
                        ("cosine", dict(lr_schedule="cosine"))):
        fits[name] = Dynamics(OBS, ACT, dataclasses.replace(base_cfg, **extra)).fit(
            shared, jax.random.PRNGKey(0), progress=False)[0]
    leaves = {k: [np.asarray(x) for x in jax.tree_util.tree_leaves(m.params)] for k, m in fits.items()}
    for a, b in zip(leaves["constant"], leaves["flat"]):
        np.testing.assert_array_equal(a, b)
    assert max(np.max(np.abs(a - b)) for a, b in zip(leaves["constant"], leaves["cosine"])) > 1e-3
    cosine = Dynamics(OBS, ACT, dataclasses.replace(base_cfg, lr_schedule="cosine"))
    cat = lambda a, b: Transitions(*(np.concatenate([x, y]) for x, y in zip(a, b)))  # noqa: E731
    one_by_one = [cosine.fit(cat(shared, o), jax.random.PRNGKey(1), progress=False, init=fits["constant"], max_epochs=3)
                  for o in owns]
    lanes = cosine.fit_lanes(shared, owns, [jax.random.PRNGKey(1)] * 2, fits["constant"], max_epochs=3, progress=False)
    for (m1, i1), (m2, i2) in zip(one_by_one, lanes):
        for a, b in zip(jax.tree_util.tree_leaves(m1.params), jax.tree_util.tree_leaves(m2.params)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-6)
        assert i1["grad_steps"] == i2["grad_steps"]
    assert lanes[0][1]["grad_steps"] != lanes[1][1]["grad_steps"]


def test_fit_stops_at_a_target_holdout_mse():
    data, _ = linear_system(3000, 0)
    cfg = DynamicsConfig(num_members=3, num_elites=2, hidden=(32, 32), weight_decay=(0.0, 0.0, 0.0), max_epochs=30,
                         patience=100)
    dyn = Dynamics(OBS, ACT, cfg)
    _, free = dyn.fit(data, jax.random.PRNGKey(0), progress=False, max_epochs=8)
    target = free["history"][3]["holdout_mse_elites"]
    model, info = dyn.fit(data, jax.random.PRNGKey(0), progress=False, target_mse=target)
    assert info["stop"] == "target" and info["epochs"] == 4 and info["holdout_mse_elites"] <= target
