"""Checkpoints (the only orbax importer) and small pytree files.

* ``Checkpointer(run_dir)``: orbax ``CheckpointManager`` under ``run_dir/checkpoints``.
  Orbax writes a step into a temporary folder and renames it when complete, so a save
  interrupted mid-write is never listed, and never restored.
* ``save_tree`` / ``load_tree``: one pytree in an orbax folder (fitted dynamics models
  in the model cache); orbax finalises the folder only once it is complete.

Restores place every leaf whose template carries no sharding (``jax.eval_shape`` output) on
this process's first device, not on the device recorded at save time: a run checkpointed on
a GPU resumes on a CPU and the other way round.
"""

from __future__ import annotations

import os

import jax


class Checkpointer:
    def __init__(self, run_dir: str, max_to_keep: int = 2):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.dir = os.path.abspath(os.path.join(run_dir, "checkpoints"))
        self.mgr = ocp.CheckpointManager(self.dir, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep))

    def latest_step(self) -> int | None:
        return self.mgr.latest_step()

    def all_steps(self) -> list[int]:
        """The complete checkpoints' steps, newest first."""
        return sorted(self.mgr.all_steps(), reverse=True)

    def set_aside(self, step: int) -> str:
        """Moves checkpoint ``step`` out of the manager's folder (to ``checkpoints_unreadable/``
        beside it), so a later save of that step starts clean; returns where it went."""
        import shutil
        import time

        dest = os.path.join(os.path.dirname(self.dir), "checkpoints_unreadable", f"{step}-{int(time.time())}")
        os.makedirs(os.path.dirname(dest), exist_ok=True)
        shutil.move(os.path.join(self.dir, str(step)), dest)
        self.mgr.reload()
        return dest

    def save(self, step: int, tree) -> None:
        self.mgr.save(step, args=self._ocp.args.StandardSave(tree))
        self.mgr.wait_until_finished()

    def restore(self, like, step: int | None = None):
        step = self.latest_step() if step is None else step
        abstract = restore_target(like)
        return self.mgr.restore(step, args=self._ocp.args.StandardRestore(abstract))

    def close(self):
        self.mgr.close()


def restore_target(like):
    """``like``'s leaves as ``ShapeDtypeStruct``s; a leaf with no sharding of its own gets this
    process's first device (orbax would otherwise use the saved one, which may not exist here)."""
    import orbax.checkpoint as ocp

    here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])

    def one(x):
        s = ocp.utils.to_shape_dtype_struct(x)
        if isinstance(s, jax.ShapeDtypeStruct) and s.sharding is None:
            s = jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=here)
        return s

    return jax.tree_util.tree_map(one, like)


def save_tree(path: str, tree) -> None:
    import orbax.checkpoint as ocp

    ck = ocp.StandardCheckpointer()
    ck.save(os.path.abspath(path), tree)
    ck.wait_until_finished()
    ck.close()


def load_tree(path: str, like):
    import orbax.checkpoint as ocp

    ck = ocp.StandardCheckpointer()
    out = ck.restore(os.path.abspath(path), restore_target(like))
    ck.close()
    return out
