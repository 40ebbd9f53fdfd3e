"""``python -m mboil_jax.data make --env E --kind {expert,expert_det,w,n,mix} [--size N] [--seed S] [--generator G]``."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Annotated, Literal

import tyro

from mboil_jax.util.validation import Range


@dataclasses.dataclass(frozen=True)
class MakeArgs:
    """Generate a dataset from the shipped policies and cache it."""

    env: Literal["hopper", "halfcheetah", "walker2d"] = "hopper"
    kind: Literal["expert", "expert_det", "w", "n", "mix"] = "expert"
    """expert: the expert's sampled actions (SAC demonstrations); expert_det: its deterministic
    actions; w: the learning-curve policies' buffer; n: uniform random actions; mix: expert
    episodes (sampled, disjoint from the demonstrations) plus 10 random episodes per expert one"""
    size: int | None = None
    """transitions (w, n; default 1M) or episodes (expert, expert_det: default 50; mix: expert
    episodes, default 200)"""
    seed: int = 0
    data_dir: str | None = None
    """default: ~/.cache/mboil_jax/datasets"""
    force: bool = False
    """rebuild even if the file exists"""
    generator: int = 2
    """2: actions on a 2^-16 grid, the same bits under any BLAS kernels (files end in _g2); 1:
    the generator of the cells recorded before it (their bits: OPENBLAS_CORETYPE=SkylakeX on a
    CPU with AVX-512)"""


MAKE_RANGES = {"size": Range(lo=1, integer=True), "seed": Range(lo=0, integer=True),
               "generator": Range(lo=1, hi=2, integer=True)}
IMPORT_RANGES: dict = {}


@dataclasses.dataclass(frozen=True)
class ImportArgs:
    """Convert a local D4RL HDF5 file or Minari dataset folder into our format."""

    path: tyro.conf.Positional[str]
    from_: Annotated[Literal["d4rl-hdf5", "minari"], tyro.conf.arg(name="from")] = "d4rl-hdf5"
    env: Literal["hopper", "halfcheetah", "walker2d"] = "hopper"
    kind: str = "imported"
    """label stored in the sidecar (expert, w, n, medium-replay, ...)"""
    out: str | None = None
    """output .npz (default: DATA_DIR/ENV_KIND_imported.npz)"""
    data_dir: str | None = None


def import_(args: ImportArgs) -> dict:
    import os

    from mboil_jax.data.generate import default_data_dir
    from mboil_jax.data.importers import from_d4rl_hdf5, from_minari
    from mboil_jax.data.schema import load_dataset, save_dataset, validate_arrays, env_dims

    ds = from_d4rl_hdf5(args.path) if args.from_ == "d4rl-hdf5" else from_minari(args.path)
    d, a, nq, nv = env_dims(args.env)
    validate_arrays(args.path, ds.arrays(), d, a, nq, nv)
    out = args.out or os.path.join(args.data_dir or default_data_dir(), f"{args.env}_{args.kind}_imported.npz")
    side = save_dataset(out, ds, dict(ds.meta, env=args.env, kind=args.kind))
    back = load_dataset(out, env=args.env)
    return {"path": out, "size": len(back), "episodes": back.num_episodes, "sha256": side["sha256"],
            "has_qpos_qvel": back.qpos is not None}


def make(args: MakeArgs) -> dict:
    import os

    from mboil_jax.data.generate import dataset_path, ensure_dataset

    path = dataset_path(args.env, args.kind, args.size, args.seed, args.data_dir, args.generator)
    if args.force and os.path.exists(path):
        os.unlink(path)
    t = time.time()
    ds, path = ensure_dataset(args.env, args.kind, args.size, args.seed, args.data_dir, generator=args.generator)
    out = {"path": path, "size": len(ds), "episodes": ds.num_episodes, "sha256": ds.meta.get("sha256"),
           "wall_s": round(time.time() - t, 1), "build_wall_s": ds.meta.get("build_wall_s")}
    for k in ("return_mean", "return_min", "return_max"):
        if k in ds.meta:
            out[k] = ds.meta[k]
    return out


def main(argv=None):
    from mboil_jax.data.schema import DatasetError

    from mboil_jax.util.validation import check

    cmd = tyro.extras.subcommand_cli_from_dict({"make": MakeArgs, "import": ImportArgs}, args=argv)
    try:
        check(cmd, MAKE_RANGES if isinstance(cmd, MakeArgs) else IMPORT_RANGES)
        print(json.dumps(make(cmd) if isinstance(cmd, MakeArgs) else import_(cmd)))
    except (DatasetError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
