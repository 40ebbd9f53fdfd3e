"""Policies trained on the datasets alone (BC, the weighted-BC peers): trained for every lane
in chunks of steps with a checkpoint after each, saved, then evaluated in the true environment
a chunk of lanes at a time, each chunk's returns saved as it finishes. A run cut off anywhere
resumes where it stopped and gives the same record as one that was never stopped.

Files in the work directory, for a result ``name`` whose policy lives in ``policy_dir``:

* ``name_training/checkpoints/``, ``name.training.json``: the training state after the last
  finished chunk (orbax) and that chunk's step count, last-step metrics and wall time;
* ``policy_dir/``: the trained params of every lane (orbax; finalised only once complete);
* ``name.trained.json``: the training record, written after ``policy_dir`` (marks it complete);
* ``name.eval.json``: returns ``[S][episodes]`` of the lanes evaluated so far (``null`` for the rest);
* ``name.json``: the finished result, written last (the files above but ``policy_dir`` are then removed).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable

import numpy as np

from mboil_jax.method.lanes import LaneTraining
from mboil_jax.util.io import atomic_write_json

EVAL_CHUNK_LANES = 20
"""lanes evaluated (and saved) together: one cell of 20 seeds"""
TRAIN_CHUNK_STEPS = 5000
"""training steps between checkpoints (BC's 20,000 steps: four)"""


def _read(path: str):
    with open(path) as f:
        return json.load(f)


def train_in_chunks(work_dir: str, name: str, training: LaneTraining, chunk_steps: int = TRAIN_CHUNK_STEPS):
    """Runs ``training`` to its last step, resuming from ``name``'s checkpoint in ``work_dir``,
    and saving one after every ``chunk_steps``: (final state, record with ``train_wall_s``)."""
    import jax

    from mboil_jax.run.checkpoint import Checkpointer

    meta_path = os.path.join(work_dir, f"{name}.training.json")
    ck = Checkpointer(os.path.join(work_dir, f"{name}_training"))
    try:
        meta = _read(meta_path) if os.path.exists(meta_path) else None
        if meta is not None and meta["step"] in ck.all_steps():
            state = ck.restore(jax.eval_shape(training.init), meta["step"])
        else:
            state, meta = training.init(), {"step": 0, "last": None, "wall_s": 0.0}
        while meta["step"] < training.steps:
            t = time.time()
            num = min(chunk_steps, training.steps - meta["step"])
            state, m = training.advance(state, meta["step"], num)
            last = {k: np.asarray(x)[:, -1].tolist() for k, x in m.items()}
            ck.save(meta["step"] + num, state)
            meta = {"step": meta["step"] + num, "last": last, "wall_s": round(meta["wall_s"] + time.time() - t, 1)}
            atomic_write_json(meta_path, meta)  # after the checkpoint it names
    finally:
        ck.close()
    return state, dict(training.record(meta["last"]), train_wall_s=meta["wall_s"])


def train_then_evaluate(work_dir: str, name: str, policy_dir: str, training: LaneTraining,
                        evaluate: Callable[[object, int], np.ndarray], ref, num_lanes: int,
                        chunk_lanes: int = EVAL_CHUNK_LANES, chunk_steps: int = TRAIN_CHUNK_STEPS
                        ) -> tuple[dict, object]:
    """Trains (``train_in_chunks``) unless a complete trained policy is in ``work_dir``, then
    evaluates the lanes not yet evaluated in chunks of ``chunk_lanes`` (``evaluate(params [n,
    ...], n) -> returns [n, episodes]``). Returns (result, params): the result holds the
    training record, ``returns`` (per lane, mean over episodes), ``scores`` (normalised with
    ``ref``) and ``wall_s`` (training plus evaluation, summed over resumes). A finished
    ``name.json`` is returned as it is."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.run.checkpoint import load_tree, save_tree
    from mboil_jax.run.evaluate import normalise

    done, trained = os.path.join(work_dir, f"{name}.json"), os.path.join(work_dir, f"{name}.trained.json")
    partial, pdir = os.path.join(work_dir, f"{name}.eval.json"), os.path.join(work_dir, policy_dir)
    def load_policy():  # the params' structure from an abstract init: nothing computed
        return load_tree(pdir, {"policy": jax.eval_shape(lambda: training.policy(training.init()))})["policy"]

    if os.path.exists(done) and os.path.exists(pdir):
        return _read(done), load_policy()
    if os.path.exists(trained) and os.path.exists(pdir):
        record = _read(trained)
        params = load_policy()
    else:
        state, record = train_in_chunks(work_dir, name, training, chunk_steps)
        params = training.policy(state)
        if os.path.exists(pdir):
            shutil.rmtree(pdir)
        save_tree(pdir, {"policy": params})
        atomic_write_json(trained, record)  # after the policy: marks it complete
    ev = _read(partial) if os.path.exists(partial) else {"returns": [None] * num_lanes, "wall_s": 0.0}
    if len(ev["returns"]) != num_lanes:
        raise ValueError(f"{partial} holds {len(ev['returns'])} lanes, this run has {num_lanes}")
    for lo in range(0, num_lanes, chunk_lanes):
        idx = list(range(lo, min(lo + chunk_lanes, num_lanes)))
        if all(ev["returns"][j] is not None for j in idx):
            continue
        t = time.time()
        sel = jnp.asarray(idx)
        sub = jax.tree_util.tree_map(lambda x, sel=sel: x[sel], params)
        rets = np.asarray(evaluate(sub, len(idx)))
        for j, r in zip(idx, rets):
            ev["returns"][j] = [float(x) for x in r]
        ev["wall_s"] = round(ev["wall_s"] + time.time() - t, 1)
        atomic_write_json(partial, ev)
    rets = np.asarray(ev["returns"], np.float64)
    result = {"scores": normalise(rets.mean(1), ref).tolist(), "returns": rets.mean(1).tolist(), **record,
              "eval_wall_s": ev["wall_s"], "wall_s": round(record["train_wall_s"] + ev["wall_s"], 1)}
    atomic_write_json(done, result)  # last: marks the result complete
    for p in (trained, partial, os.path.join(work_dir, f"{name}.training.json")):
        if os.path.exists(p):
            os.remove(p)
    shutil.rmtree(os.path.join(work_dir, f"{name}_training"), ignore_errors=True)
    return result, params
