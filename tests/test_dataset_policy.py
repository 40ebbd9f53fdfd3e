"""BC / weighted BC are saved once trained and evaluated a chunk of lanes at a time: a run cut
off in training or part-way through the evaluation resumes and gives the record of an
uninterrupted run, without training again or re-evaluating the lanes already done."""

import json
import os

import numpy as np
import pytest

from mboil_jax.run.dataset_policy import train_then_evaluate

S, EPISODES, STEPS = 5, 3, 10
REF = (0.0, 10.0)


def _params():
    import jax.numpy as jnp

    lanes = np.arange(S, dtype=np.float32)
    return {"w": jnp.asarray(lanes[:, None] * np.ones((S, 4), np.float32)), "b": jnp.asarray(-lanes)}


class Calls:
    """A ``LaneTraining`` of ``STEPS`` steps (the state counts them per lane) and an evaluator,
    counting their calls; a cut-off (``KeyboardInterrupt``) on the ``fail_at``-th evaluation or
    the ``fail_chunk``-th training chunk."""

    def __init__(self, fail_at=None, fail_chunk=None):
        self.inits, self.chunks, self.evals, self.lanes = 0, [], 0, []
        self.fail_at, self.fail_chunk = fail_at, fail_chunk

    def init(self):
        self.inits += 1
        p = _params()
        return {"w": p["w"] * 0, "b": p["b"]}

    def advance(self, state, start, num):
        self.chunks.append((start, num))
        if self.fail_chunk is not None and len(self.chunks) == self.fail_chunk:
            raise KeyboardInterrupt("cut off in training")
        w = state["w"] + num * _params()["w"] / STEPS  # after all STEPS: lane j's w is j
        return {"w": w, "b": state["b"]}, {"loss": np.full((S, num), float(start + num))}

    def training(self):
        from mboil_jax.method.lanes import LaneTraining

        return LaneTraining(steps=STEPS, init=self.init, advance=self.advance, policy=lambda st: st,
                            record=lambda last: {"steps": STEPS, "final_loss": last["loss"]})

    def evaluate(self, params, n):
        self.evals += 1
        if self.fail_at is not None and self.evals == self.fail_at:
            raise KeyboardInterrupt("cut off in evaluation")
        w, b = np.asarray(params["w"]), np.asarray(params["b"])
        assert w.shape == (n, 4) and b.shape == (n,)
        self.lanes += [int(round(x)) for x in w[:, 0]]
        return np.round(w[:, :1]) + np.arange(EPISODES)[None, :] - b[:, None]  # lane j: 2j + episode index


def _run(work_dir, calls):
    return train_then_evaluate(str(work_dir), "bc", "bc_policy", calls.training(), calls.evaluate, REF, S,
                               chunk_lanes=2, chunk_steps=4)


def test_uninterrupted_record_maps_each_lane_to_its_own_returns(tmp_path):
    calls = Calls()
    res, params = _run(tmp_path, calls)
    assert calls.chunks == [(0, 4), (4, 4), (8, 2)] and calls.evals == 3 and calls.lanes == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(res["returns"], [2 * j + 1 for j in range(S)])
    np.testing.assert_allclose(res["scores"], [(2 * j + 1) / 10 for j in range(S)])
    assert res["steps"] == STEPS and res["final_loss"] == [10.0] * S and res["wall_s"] == pytest.approx(res["train_wall_s"] + res["eval_wall_s"], abs=0.11)
    assert sorted(os.listdir(tmp_path)) == ["bc.json", "bc_policy"]
    # finished: reused as it is
    again = Calls()
    res2, params2 = _run(tmp_path, again)
    assert again.chunks == [] and again.evals == 0 and res2 == res
    np.testing.assert_array_equal(np.asarray(params2["w"]), np.asarray(params["w"]))


def test_cut_off_in_evaluation_resumes_without_training_or_redoing_done_lanes(tmp_path):
    whole, _ = _run(tmp_path / "a", Calls())
    cut = Calls(fail_at=2)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path / "b", cut)
    assert len(cut.chunks) == 3 and not os.path.exists(tmp_path / "b" / "bc.json")
    saved = json.load(open(tmp_path / "b" / "bc.eval.json"))["returns"]
    assert [r is not None for r in saved] == [True, True, False, False, False]
    resumed = Calls()
    res, _ = _run(tmp_path / "b", resumed)
    assert resumed.chunks == [] and resumed.lanes == [2, 3, 4]
    drop = ("wall_s", "train_wall_s", "eval_wall_s")
    assert {k: v for k, v in res.items() if k not in drop} == {k: v for k, v in whole.items() if k not in drop}
    assert sorted(os.listdir(tmp_path / "b")) == ["bc.json", "bc_policy"]


def test_cut_off_in_training_resumes_from_the_last_finished_chunk(tmp_path):
    whole, _ = _run(tmp_path / "a", Calls())
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path / "b", Calls(fail_chunk=3))  # after the chunk of steps 4-7 was saved
    assert json.load(open(tmp_path / "b" / "bc.training.json"))["step"] == 8
    assert not os.path.exists(tmp_path / "b" / "bc_policy")
    resumed = Calls()
    res, params = _run(tmp_path / "b", resumed)
    assert resumed.chunks == [(8, 2)]
    np.testing.assert_allclose(np.asarray(params["w"])[:, 0], np.arange(S), rtol=1e-6)
    drop = ("wall_s", "train_wall_s", "eval_wall_s")
    assert {k: v for k, v in res.items() if k not in drop} == {k: v for k, v in whole.items() if k not in drop}
    assert sorted(os.listdir(tmp_path / "b")) == ["bc.json", "bc_policy"]
    with pytest.raises(KeyboardInterrupt):  # cut off in the first chunk: nothing saved, starts again
        _run(tmp_path / "c", Calls(fail_chunk=1))
    again = Calls()
    _run(tmp_path / "c", again)
    assert again.chunks == [(0, 4), (4, 4), (8, 2)]


def _lanes_and_one_call(name):
    """(``LaneTraining``, params of the same lanes trained in one call) for BC or a weighted BC."""
    from mboil_jax.data import Dataset
    from mboil_jax.method import bc, weighted_bc
    from mboil_jax.method.ppo import ActorCritic, PolicyConfig

    rng = np.random.default_rng(0)

    def data(n, episodes, d=3, a=2):
        obs = rng.normal(size=(n, d)).astype(np.float32)
        return Dataset(observations=obs, actions=np.tanh(rng.normal(size=(n, a))).astype(np.float32),
                       next_observations=(obs + 0.1).astype(np.float32), rewards=np.zeros(n, np.float32),
                       terminals=np.zeros(n, bool), timeouts=np.zeros(n, bool),
                       episode=np.repeat(np.arange(episodes), n // episodes).astype(np.int32),
                       qpos=np.zeros((n, 2)), qvel=np.zeros((n, 2)))

    subsets, supp = [data(20, 2), data(10, 1)], data(60, 6)
    ac = ActorCritic(3, 2, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,)))
    if name == "bc":
        return bc.bc_lanes(ac, subsets, [0, 1], 30), bc.train_bc_seeds(ac, subsets, [0, 1], 30)[0]
    return (weighted_bc.lanes_training(ac, name, subsets, [0, 1], supp, 30),
            weighted_bc.train_seeds(ac, name, subsets, [0, 1], supp, 30)[0])


@pytest.mark.parametrize("name", ["bc", "dwbc"])  # the chunking is the same code for every weighted method
def test_training_in_chunks_equals_one_call(name):
    """The real trainers: steps 0-11, 12-23, 24-29 as three calls give bit for bit the params of
    all 30 steps as one, so a resumed run trains what an uninterrupted one trains."""
    import jax

    training, whole = _lanes_and_one_call(name)
    state = training.init()
    for start, num in ((0, 12), (12, 12), (24, 6)):
        state, m = training.advance(state, start, num)
        assert all(np.asarray(x).shape[:2] == (2, num) for x in m.values())
    for x, y in zip(jax.tree_util.tree_leaves(training.policy(state)), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert set(training.record({k: np.zeros(2) for k in m})) >= {"steps"}


def test_a_partial_evaluation_of_another_lane_count_is_refused(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, Calls(fail_at=2))
    with pytest.raises(ValueError, match="holds 5 lanes, this run has 4"):
        train_then_evaluate(str(tmp_path), "bc", "bc_policy", Calls().training(), Calls().evaluate, REF, 4)
