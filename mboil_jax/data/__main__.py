"""``python -m mboil_jax.data make --env E --kind {expert,w,n} [--size N] [--seed S]``."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Literal


@dataclasses.dataclass(frozen=True)
class MakeArgs:
    """Generate a dataset from the shipped policies and cache it."""

    env: Literal["hopper", "halfcheetah", "walker2d"] = "hopper"
    kind: Literal["expert", "w", "n"] = "expert"
    size: int | None = None
    """transitions (w, n; default 1M) or episodes (expert; default 50)"""
    seed: int = 0
    data_dir: str | None = None
    """default: ~/.cache/mboil_jax/datasets"""
    force: bool = False
    """rebuild even if the file exists"""


def make(args: MakeArgs) -> dict:
    import os

    from mboil_jax.data.generate import dataset_path, ensure_dataset

    path = dataset_path(args.env, args.kind, args.size, args.seed, args.data_dir)
    if args.force and os.path.exists(path):
        os.unlink(path)
    t = time.time()
    ds, path = ensure_dataset(args.env, args.kind, args.size, args.seed, args.data_dir)
    out = {"path": path, "size": len(ds), "episodes": ds.num_episodes, "sha256": ds.meta.get("sha256"),
           "wall_s": round(time.time() - t, 1), "build_wall_s": ds.meta.get("build_wall_s")}
    for k in ("return_mean", "return_min", "return_max"):
        if k in ds.meta:
            out[k] = ds.meta[k]
    return out


def main(argv=None):
    import tyro

    from mboil_jax.data.schema import DatasetError

    cmd = tyro.extras.subcommand_cli_from_dict({"make": MakeArgs}, args=argv)
    try:
        print(json.dumps(make(cmd)))
    except (DatasetError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
