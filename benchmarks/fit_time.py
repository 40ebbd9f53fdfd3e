"""Time to a converged dynamics model: fits the ensemble on a behaviour dataset (default
hopper ``w``, 1M transitions) with the given fit settings until the elites' holdout MSE
reaches a target, or to early stopping / the epoch cap.

    python benchmarks/fit_time.py [--env hopper] [--batch 256] [--lr 1e-3] [--schedule constant]
        [--target-mse X | --target-from mboil_jax/assets/fit_reference.json] [--max-epochs 200]
        [--steps-per-epoch N] [--write-reference]

The target is the final elite holdout MSE of a full reference fit (``--write-reference``
runs one: today's default settings, to early stopping, and stores its result with command,
commit and hardware under the env's key in ``--target-from``). Without either target flag
the fit runs to early stopping and ``reached`` is null. The dataset is built first if it is
not cached (not timed); ``fit_s`` is the fit alone, compilation included. The matmul rate
counts the training steps' forward and backward products (3 x the forward FLOPs).

Last line: JSON ``{"env", "fit_s", "steps", "batch", "holdout_mse", "target_mse", "reached",
"samples_per_s", "gflop_per_s", "device", ...}`` (plus the settings, epochs, stop reason and
the elite holdout MSE after every epoch with its step count and wall time).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import mboil_jax  # noqa: F401  (before jax: importing it sets XLA_FLAGS before JAX starts)
import jax

from mboil_jax.run.fit_reference import REFERENCE_FILE as REFERENCE  # noqa: E402


def matmul_flops_per_step(cfg, d: int, a: int, batch: int) -> float:
    """Forward + backward matmul FLOPs of one minibatch step of the whole ensemble."""
    dims = [d + a, *cfg.hidden, 2 * d]
    return 3 * 2 * cfg.num_members * batch * sum(i * o for i, o in zip(dims[:-1], dims[1:]))


def main(argv=None):
    from mboil_jax.data.generate import ensure_dataset
    from mboil_jax.envs import get_task
    from mboil_jax.method.dynamics import Dynamics, DynamicsConfig, Transitions
    from mboil_jax.run.config import PRESETS
    from mboil_jax.util.provenance import device_name, git_commit

    defaults = DynamicsConfig()
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="hopper")
    ap.add_argument("--kind", default="w")
    ap.add_argument("--batch", type=int, default=defaults.batch_size)
    ap.add_argument("--lr", type=float, default=defaults.lr)
    ap.add_argument("--schedule", choices=("constant", "cosine"), default=defaults.lr_schedule)
    ap.add_argument("--final-frac", type=float, default=defaults.lr_final_frac)
    ap.add_argument("--warmup", type=int, default=defaults.lr_warmup_steps, help="warm-up steps")
    ap.add_argument("--max-epochs", type=int, default=PRESETS["paper"]["model_max_epochs"])
    ap.add_argument("--steps-per-epoch", type=int, default=None,
                    help="default: one pass over the training split (at least the paper preset's minimum)")
    ap.add_argument("--patience", type=int, default=defaults.patience)
    ap.add_argument("--max-holdout", type=int, default=defaults.max_holdout)
    tgt = ap.add_mutually_exclusive_group()
    tgt.add_argument("--target-mse", type=float, default=None)
    tgt.add_argument("--target-from", default=None, help=f"a reference file (e.g. {os.path.relpath(REFERENCE)})")
    ap.add_argument("--write-reference", action="store_true",
                    help="store this fit's result as the env's reference in --target-from (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    target = args.target_mse
    if args.target_from and not args.write_reference:
        with open(args.target_from) as f:
            refs = json.load(f)
        if args.env not in refs:
            sys.exit(f"{args.target_from}: no reference fit for env {args.env!r} (has {sorted(refs)})")
        target = float(refs[args.env]["holdout_mse"])
    if args.write_reference and target is not None:
        sys.exit("--write-reference runs the reference fit itself: give no target")

    ds, _ = ensure_dataset(args.env, args.kind, progress=False)
    d, a = ds.observations.shape[1], ds.actions.shape[1]
    cfg = dataclasses.replace(defaults, batch_size=args.batch, lr=args.lr, lr_schedule=args.schedule,
                              lr_final_frac=args.final_frac, lr_warmup_steps=args.warmup, max_epochs=args.max_epochs,
                              steps_per_epoch=args.steps_per_epoch, patience=args.patience,
                              max_holdout=args.max_holdout,
                              min_steps_per_epoch=PRESETS["paper"]["model_min_steps_per_epoch"])
    dyn = Dynamics(d, a, cfg, task=get_task(args.env))
    trans = Transitions(ds.observations, ds.actions, ds.next_observations)
    curve, t0 = [], time.perf_counter()

    def log(rec):
        curve.append({"steps": rec["grad_steps"], "s": round(time.perf_counter() - t0, 2),
                      "holdout_mse": round(rec["holdout_mse_elites"], 6)})
        print(json.dumps(curve[-1]), file=sys.stderr, flush=True)

    model, info = dyn.fit(trans, jax.random.PRNGKey(args.seed), progress=False, log=log, target_mse=target)
    jax.block_until_ready(model)
    wall = time.perf_counter() - t0
    steps = info["grad_steps"]
    out = {"env": args.env, "fit_s": round(wall, 1), "steps": steps, "batch": args.batch,
           "holdout_mse": round(info["holdout_mse_elites"], 6), "target_mse": target,
           "reached": None if target is None else info["stop"] == "target",
           "samples_per_s": round(steps * args.batch / wall), "gflop_per_s":
           round(steps * matmul_flops_per_step(cfg, d, a, args.batch) / wall / 1e9, 1), "device": device_name(),
           "kind": args.kind, "transitions": int(ds.observations.shape[0]), "lr": args.lr, "schedule": args.schedule,
           "final_frac": args.final_frac, "warmup": args.warmup, "max_epochs": args.max_epochs,
           "steps_per_epoch": steps // max(info["epochs"], 1), "epochs": info["epochs"], "stop": info["stop"],
           "commit": git_commit(), "command": "python benchmarks/fit_time.py " + " ".join(sys.argv[1:] if argv is None
                                                                                       else argv),
           "curve": curve}
    if args.write_reference:
        path = args.target_from or REFERENCE
        refs = json.load(open(path)) if os.path.exists(path) else {}
        refs[args.env] = {k: out[k] for k in ("holdout_mse", "fit_s", "steps", "batch", "lr", "schedule", "epochs",
                                              "stop", "device", "commit", "command", "transitions", "kind")}
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(refs, f, indent=1)
        os.replace(tmp, path)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
