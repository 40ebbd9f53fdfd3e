"""BC / weighted BC are saved once trained and evaluated a chunk of lanes at a time: a run cut
off in training or part-way through the evaluation resumes and gives the record of an
uninterrupted run, without training again or re-evaluating the lanes already done."""

import json
import os

import numpy as np
import pytest

from mboil_jax.run.dataset_policy import train_then_evaluate

S, EPISODES = 5, 3
REF = (0.0, 10.0)


def _params():
    import jax.numpy as jnp

    lanes = np.arange(S, dtype=np.float32)
    return {"w": jnp.asarray(lanes[:, None] * np.ones((S, 4), np.float32)), "b": jnp.asarray(-lanes)}


def _like():
    import jax.numpy as jnp

    return {"w": jnp.zeros((S, 4), jnp.float32), "b": jnp.zeros((S,), jnp.float32)}


class Calls:
    """Counts train / evaluate calls; ``evaluate`` raises on its ``fail_at``-th call (a cut-off)."""

    def __init__(self, fail_at=None, fail_train=False):
        self.trains, self.evals, self.lanes = 0, 0, []
        self.fail_at, self.fail_train = fail_at, fail_train

    def train(self):
        self.trains += 1
        if self.fail_train:
            raise KeyboardInterrupt("cut off in training")
        return _params(), {"steps": 7}

    def evaluate(self, params, n):
        self.evals += 1
        if self.fail_at is not None and self.evals == self.fail_at:
            raise KeyboardInterrupt("cut off in evaluation")
        w, b = np.asarray(params["w"]), np.asarray(params["b"])
        assert w.shape == (n, 4) and b.shape == (n,)
        self.lanes += [int(x) for x in w[:, 0]]
        return w[:, :1] + np.arange(EPISODES)[None, :] - b[:, None]  # lane j: 2j + episode index


def _run(work_dir, calls):
    return train_then_evaluate(str(work_dir), "bc", "bc_policy", calls.train, _like, calls.evaluate, REF, S,
                               chunk_lanes=2)


def test_uninterrupted_record_maps_each_lane_to_its_own_returns(tmp_path):
    calls = Calls()
    res, params = _run(tmp_path, calls)
    assert calls.trains == 1 and calls.evals == 3 and calls.lanes == [0, 1, 2, 3, 4]  # chunks of 2, 2, 1
    np.testing.assert_allclose(res["returns"], [2 * j + 1 for j in range(S)])
    np.testing.assert_allclose(res["scores"], [(2 * j + 1) / 10 for j in range(S)])
    assert res["steps"] == 7 and res["wall_s"] == pytest.approx(res["train_wall_s"] + res["eval_wall_s"], abs=0.11)
    assert sorted(os.listdir(tmp_path)) == ["bc.json", "bc_policy"]
    # finished: reused as it is
    again = Calls()
    res2, params2 = _run(tmp_path, again)
    assert again.trains == again.evals == 0 and res2 == res
    np.testing.assert_array_equal(np.asarray(params2["w"]), np.asarray(params["w"]))


def test_cut_off_in_evaluation_resumes_without_training_or_redoing_done_lanes(tmp_path):
    whole, _ = _run(tmp_path / "a", Calls())
    cut = Calls(fail_at=2)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path / "b", cut)
    assert cut.trains == 1 and not os.path.exists(tmp_path / "b" / "bc.json")
    saved = json.load(open(tmp_path / "b" / "bc.eval.json"))["returns"]
    assert [r is not None for r in saved] == [True, True, False, False, False]
    resumed = Calls()
    res, _ = _run(tmp_path / "b", resumed)
    assert resumed.trains == 0 and resumed.lanes == [2, 3, 4]
    drop = ("wall_s", "train_wall_s", "eval_wall_s")
    assert {k: v for k, v in res.items() if k not in drop} == {k: v for k, v in whole.items() if k not in drop}
    assert sorted(os.listdir(tmp_path / "b")) == ["bc.json", "bc_policy"]


def test_cut_off_in_training_marks_nothing_complete(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, Calls(fail_train=True))
    assert os.listdir(tmp_path) == []
    calls = Calls()
    res, _ = _run(tmp_path, calls)
    assert calls.trains == 1 and len(res["scores"]) == S


def test_a_partial_evaluation_of_another_lane_count_is_refused(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, Calls(fail_at=2))
    with pytest.raises(ValueError, match="holds 5 lanes, this run has 4"):
        train_then_evaluate(str(tmp_path), "bc", "bc_policy", Calls().train, _like, Calls().evaluate, REF, 4)
