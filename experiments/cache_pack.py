"""Pack the model cache's fits of whole datasets for another machine, so that its runs load them
instead of fitting them again.

    python experiments/cache_pack.py CACHE_DIR OUT.tgz

``CACHE_DIR`` is laid out as ``~/.cache/mboil_jax`` (``datasets/*.npz.json``, ``datasets/models/``).
A fit of a whole dataset (its info's ``data_sha256`` is a cached dataset's ``sha256``: the shared fit
every cell on that behaviour data fine-tunes from, the slow one) goes into ``OUT.tgz`` under the same
paths, its info file included; the per-subset fine-tunes (short fits on behaviour + expert rows),
snapshots, locks and half-written saves stay out. A model's cache tag hashes its data's content, and
datasets of generator 2 have the same bits on every host (the GPU pipelines' generator check), so the
tags match on the other machine: ``CACHE_IN=<the unpacked folder>`` (gpu_pipeline.sh) loads them, and
a record that uses one keeps the ``fit_segments`` of the machine that fitted it. Prints the packed
models, one JSON line each; writes nothing and exits 0 when there are none; the archive is written
beside and renamed, so a cut-off pack leaves no partial file.
"""

from __future__ import annotations

import glob
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the package, not installed on a GPU host
from mboil_jax.util.io import atomic_write_tgz  # noqa: E402


def whole_dataset_fits(cache_dir: str) -> list[dict]:
    """``{"tag", "dataset", "epochs", "stop"}`` of every complete cached fit of a whole cached dataset."""
    shas = {}
    for p in glob.glob(os.path.join(cache_dir, "datasets", "*.npz.json")):
        with open(p) as f:
            sha = json.load(f).get("sha256")
        if sha:
            shas[sha] = os.path.basename(p)[:-len(".json")]
    out = []
    for info_path in sorted(glob.glob(os.path.join(cache_dir, "datasets", "models", "model_*.json"))):
        model = info_path[:-len(".json")]
        if not os.path.isdir(model) or model.endswith(".partial"):
            continue
        with open(info_path) as f:
            info = json.load(f)
        if info.get("data_sha256") in shas:
            out.append({"tag": os.path.basename(model)[len("model_"):], "dataset": shas[info["data_sha256"]],
                        "epochs": info.get("epochs"), "stop": info.get("stop")})
    return out


def pack(cache_dir: str, out: str) -> list[dict]:
    fits = whole_dataset_fits(cache_dir)
    if not fits:
        return []
    atomic_write_tgz(out, cache_dir, [os.path.join("datasets", "models", f"model_{f['tag']}{suffix}")
                                      for f in fits for suffix in ("", ".json")])
    return fits


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print(__doc__.strip().split("\n\n")[1], file=sys.stderr)
        return 2
    for f in pack(*args):
        print(json.dumps(f))
    return 0


if __name__ == "__main__":
    sys.exit(main())
