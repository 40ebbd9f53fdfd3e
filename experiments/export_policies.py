"""Writes the final policy (actor and log-std; the critic is left out) and the BC policy
of finished cells as one compressed ``.npz`` per cell, small enough to commit (one exported from
another run of the cell, e.g. before it was re-run at a new lambda, is replaced):
``actor/<layer>/<kernel|bias>`` and ``bc_actor/...`` arrays ``[S, ...]``, ``log_std``
``[S, a]``, ``seeds`` ``[S]``. ``mboil_jax.run.load.exported_policy`` reads them back.

    python experiments/export_policies.py OUT_DIR RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np


def flatten(tree, prefix):
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}/{k}"))
        else:
            out[f"{prefix}/{k}"] = np.asarray(v, np.float32)
    return out


def main(out_dir, run_dirs):
    from mboil_jax.run.load import policy_params, run_config
    from mboil_jax.util.io import atomic_write

    os.makedirs(out_dir, exist_ok=True)
    for rd in run_dirs:
        name = os.path.basename(os.path.normpath(rd))
        dest = os.path.join(out_dir, f"{name}.npz")
        if not os.path.exists(os.path.join(rd, "summary.json")):
            continue
        cfg = run_config(rd)
        if os.path.exists(dest):  # kept where it is this run's policy; a cell re-run since replaces it
            with np.load(dest) as old:
                if "config_json" in old and json.loads(old["config_json"].tobytes()) == json.loads(json.dumps(cfg)):
                    continue
            print(f"replacing {dest}: it was exported from another run of {name}")
        final = policy_params(rd)
        arrays = flatten(final.actor["params"], "actor")
        arrays["log_std"] = np.asarray(final.log_std, np.float32)
        if os.path.isdir(os.path.join(rd, "bc_policy")):
            arrays.update(flatten(policy_params(rd, "bc").actor["params"], "bc_actor"))
        arrays["seeds"] = np.asarray(cfg["seeds"], np.int64)
        arrays["config_json"] = np.frombuffer(json.dumps(cfg, sort_keys=True).encode(), np.uint8)
        atomic_write(dest, lambda f: np.savez_compressed(f, **arrays))
        print(f"exported {dest} ({os.path.getsize(dest) / 1e6:.1f} MB)")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2:])
