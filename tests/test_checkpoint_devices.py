"""A checkpoint written on another device (a GPU run resumed on a CPU) restores here."""

import glob
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from mboil_jax.run import checkpoint


def _as_if_saved_on_a_gpu(folder):
    """Rewrites the saved sharding metadata under ``folder`` as a GPU host writes it."""
    files = glob.glob(os.path.join(folder, "**", "_sharding"), recursive=True)
    assert files, f"no _sharding metadata under {folder}"
    for f in files:
        meta = json.load(open(f))
        for k, v in meta.items():
            leaf = json.loads(v)
            leaf["device_str"] = "cuda:0"
            meta[k] = json.dumps(leaf)
        json.dump(meta, open(f, "w"))


def _tree():
    return {"policy": {"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones(3)}, "step": jnp.int32(7)}


def test_load_tree_restores_a_tree_saved_on_another_device(tmp_path):
    path = str(tmp_path / "tree")
    checkpoint.save_tree(path, _tree())
    _as_if_saved_on_a_gpu(path)
    out = checkpoint.load_tree(path, jax.eval_shape(_tree))
    np.testing.assert_array_equal(out["policy"]["w"], np.arange(6.0).reshape(2, 3))
    assert int(out["step"]) == 7
    assert out["policy"]["b"].devices() == {jax.local_devices()[0]}


def test_checkpointer_restores_a_step_saved_on_another_device(tmp_path):
    ck = checkpoint.Checkpointer(str(tmp_path))
    ck.save(100, _tree())
    ck.close()
    _as_if_saved_on_a_gpu(str(tmp_path / "checkpoints"))
    ck = checkpoint.Checkpointer(str(tmp_path))
    out = ck.restore(jax.eval_shape(_tree))
    ck.close()
    np.testing.assert_array_equal(out["policy"]["b"], np.ones(3))
    assert int(out["step"]) == 7
