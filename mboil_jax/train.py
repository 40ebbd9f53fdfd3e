"""``python -m mboil_jax.train``: fit T_l, train Algorithm 2 (and BC beside it), evaluate.

This module is the command line and the orchestration of one run (or a batch of cells as
lanes): inputs (``inputs``), BC (``bc``), the model-based loop (``host_loop``: per chunk of
epochs one ``jit(vmap over lanes)(scan over epochs)`` call, then true-env evaluation of every
lane, CSV/TensorBoard logs and an orbax checkpoint) and the per-cell records.
The run directory holds ``config.json``, ``metrics.csv``, ``evals.json``, TensorBoard
events, ``checkpoints/`` and, at the end, ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time

import numpy as np

from mboil_jax.envs import resolve_true_env_sim
from mboil_jax.errors import RunFault, UserError
from mboil_jax.method.lanes import slice_lanes
from mboil_jax.method.variants import POLICY_TRAINING, variant
from mboil_jax.run.config import TrainConfig
from mboil_jax.run.dataset_policy import train_then_evaluate
from mboil_jax.run.host_loop import run_model_based
from mboil_jax.run.inputs import check_run_data, load_data, prepare_run_dir, record_run_data, validate
from mboil_jax.util.io import atomic_write_json
from mboil_jax.util.provenance import device_name, git_commit


def run(cfg: TrainConfig) -> dict:
    """One run (a cell: one algorithm, data setting and expert-trajectory count, its seeds
    vmapped). Returns its summary."""
    return run_batch([cfg])[0]


# identity fields that may differ between the cells of one batch
BATCH_FREE = ("expert_trajs", "seeds", "start_states")


def run_batch(cfgs: list[TrainConfig], batch_dir: str | None = None) -> list[dict]:
    """Runs several cells that differ only in ``expert_trajs``, ``seeds`` and ``start_states``
    as one computation: every (cell, seed) pair is a *lane* of the same vmapped training step
    (expert data and start pools zero-padded per lane, each lane drawing its starts by its
    cell's mode), so the cells share one compile, one training loop
    and one evaluation per chunk. Lane (cell, seed s) computes exactly what the cell run
    alone computes for seed s (same keys, same data). Each cell's run directory gets its
    ``config.json``, ``summary.json``, ``bc_policy``, ``final_policy`` and ``models``;
    checkpoints, logs and evaluations of the batch live in ``batch_dir``."""
    cfgs = [c.resolved() for c in cfgs]
    for c in cfgs:
        validate(c)
    base = cfgs[0]
    multi = len(cfgs) > 1
    if multi:
        ref_id = {k: v for k, v in base.identity().items() if k not in BATCH_FREE}
        for c in cfgs[1:]:
            other = {k: v for k, v in c.identity().items() if k not in BATCH_FREE}
            if other != ref_id:
                diff = sorted(k for k in ref_id if ref_id[k] != other.get(k))
                raise UserError(f"the cells of a batch may differ only in {list(BATCH_FREE)}; these differ in {diff}")
        dirs = [c.run_dir or c.default_run_dir for c in cfgs]
        if len(set(dirs)) != len(dirs):
            raise UserError(f"every cell of a batch needs its own run directory, got {dirs}")
        if batch_dir is None:
            raise UserError("a batch of several cells needs a batch directory (--batch-dir)")
        if batch_dir in dirs:
            raise UserError(f"the batch directory {batch_dir} must not be one of the cells' run directories")
    from mboil_jax.run import rundir

    with rundir.RunDirLock([c.run_dir or c.default_run_dir for c in cfgs] + ([batch_dir] if multi else [])):
        return _run_locked(cfgs, batch_dir, multi)


def _run_locked(cfgs: list[TrainConfig], batch_dir: str | None, multi: bool) -> list[dict]:
    """``run_batch`` once every directory it writes is locked to this process."""
    from mboil_jax.run import rundir

    base = cfgs[0]
    run_dirs = [prepare_run_dir(c) for c in cfgs]
    work_dir = run_dirs[0]
    if multi:
        rundir.prepare(batch_dir, "batch.json", [c.identity() for c in cfgs], base.resume, base.overwrite,
                       TrainConfig.identity_defaults())
        work_dir = batch_dir
    t_start = time.time()
    commit = git_commit()  # the code this run executes (read now: the checkout may move on while it runs)
    expert, behaviour, expert_path, behaviour_path = load_data(max(cfgs, key=lambda c: c.expert_trajs))
    clock = {"data": time.time()}  # phase -> when it ended (``wall_phases``)

    import jax
    import jax.numpy as jnp

    from mboil_jax.data import select_trajectories
    from mboil_jax.envs import get_task
    from mboil_jax.method.bc import bc_lanes
    from mboil_jax.method.ppo import ActorCritic, PolicyConfig
    from mboil_jax.run.checkpoint import save_tree
    from mboil_jax.run.evaluate import D4RL_REF, evaluate_seeds, expert_reference, normalise

    try:
        ref, ref_record = expert_reference(base.env, expert, expert_path)
    except FileNotFoundError as e:
        raise UserError(str(e)) from None
    data_record = {"expert_data": expert_path, "expert_sha256": expert.checksum(), "behaviour_data": behaviour_path,
                   "behaviour_sha256": None if behaviour is None else behaviour.checksum()}
    for rd in run_dirs + ([work_dir] if multi else []):
        check_run_data(rd, data_record)  # every directory before any is written: a refused resume changes nothing
    for c, rd in zip(cfgs, run_dirs):
        os.makedirs(rd, exist_ok=True)
        atomic_write_json(os.path.join(rd, "config.json"), c.identity())
        record_run_data(rd, data_record)
    if multi:
        os.makedirs(work_dir, exist_ok=True)
        atomic_write_json(os.path.join(work_dir, "batch.json"), [c.identity() for c in cfgs])
        record_run_data(work_dir, data_record)
    task = get_task(base.env)
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    lanes = [(i, s) for i, c in enumerate(cfgs) for s in c.seeds]  # (cell index, seed)
    seeds = [s for _, s in lanes]
    S = len(lanes)
    modes = [cfgs[i].start_states for i, _ in lanes]
    mixed = len(set(modes)) > 1  # cells of several start-state modes: their lanes say which
    labels = seeds if not multi else [f"e{cfgs[i].expert_trajs}" + (f"-{cfgs[i].start_states}-" if mixed else "")
                                      + f"s{s}" for i, s in lanes]
    subsets = [select_trajectories(expert, cfgs[i].expert_trajs, s) for i, s in lanes]
    cfg = dataclasses.replace(base, seeds=tuple(seeds))  # the batch's lanes (seeds may repeat across cells)
    ac = ActorCritic(d, a, PolicyConfig(std_init=cfg.policy_std))
    act_fn = jax.jit(jax.vmap(ac.act_deterministic))
    log_lines: list[str] = []

    def say(msg):
        log_lines.append(msg)
        print(msg, flush=True)

    cells_txt = ", ".join(f"{c.expert_trajs} expert trajectories" + (f", {c.start_states} starts" if mixed else "")
                          + f" (seeds {list(c.seeds)})" for c in cfgs)
    say(f"[mboil_jax] {cfg.algo} on {cfg.env}: {cells_txt}, behaviour {cfg.behaviour}"
        f"{'' if behaviour is None else f' ({len(behaviour)} transitions)'}, device {device_name()}"
        + (f"; {len(cfgs)} cells batched as {S} lanes" if multi else ""))

    # ---------------------------------------------------------------- BC
    results: dict = {}
    v = variant(cfg.algo)
    warm = v.trains_policy and cfg.policy_init == "bc"
    bc_params = None

    def evaluate(params, n):  # [n, final_eval_episodes] returns of n lanes on common start states
        return evaluate_seeds(cfg.env, act_fn, params, n, cfg.final_eval_episodes, seed=123)

    clock["setup"] = time.time()
    if not v.own_policy or cfg.compare_bc or warm:  # BC is the method, shown beside it, or its start
        results["bc"], bc_params = train_then_evaluate(work_dir, "bc", "bc_policy",
                                                       bc_lanes(ac, subsets, seeds, cfg.bc_steps), evaluate, ref, S)
        say(f"bc: normalised score {np.mean(results['bc']['scores']):.3f} +- {np.std(results['bc']['scores']):.3f}")

    clock["bc"] = time.time()
    final_policy = bc_params
    if v.weighting is not None:
        results[cfg.algo], final_policy = train_weighted(cfg, work_dir, behaviour, subsets, ac, evaluate, ref, S,
                                                         say)
    if v.trains_policy:
        results[cfg.algo], final_policy = run_model_based(cfg, work_dir, expert, behaviour, subsets, ac, act_fn, ref,
                                                          task, say, init_policy=bc_params if warm else None,
                                                          labels=labels, start_modes=modes)
    if v.own_policy and not cfg.compare_bc:
        results.pop("bc", None)

    clock["method"] = time.time()
    wall = time.time() - t_start
    batch_models = None  # the batch's fitted models (all lanes), split per cell below
    if multi and os.path.exists(os.path.join(work_dir, "models")):
        from mboil_jax.run.load import restore_tree

        batch_models = restore_tree(os.path.join(work_dir, "models"))["models"]
    summaries = []
    method = results.get(base.algo, {})  # the method's result (every cell of a batch shares the algorithm)
    for ci, (c, rd) in enumerate(zip(cfgs, run_dirs)):
        idx = [j for j, (i, _) in enumerate(lanes) if i == ci]
        res = {k: slice_lanes(v, idx, S) for k, v in results.items()}
        for r in res.values():  # the same returns on D4RL's scale, to read against the literature
            r["d4rl_scores"] = normalise(np.asarray(r["returns"]), D4RL_REF[c.env]).tolist()
        main_scores = res[c.algo]["scores"]
        summary = {
            "algo": c.algo, "env": c.env, "behaviour": "none" if behaviour is None else c.behaviour,
            "expert_trajs": c.expert_trajs,
            "seeds": list(c.seeds), "scores": main_scores, "mean": float(np.mean(main_scores)),
            "std": float(np.std(main_scores)),
            "start_states": c.start_states, "horizon": c.horizon, "penalty": c.penalty,
            "penalty_coef": c.penalty_coef, "penalty_scale": c.penalty_scale, "epochs": c.epochs,
            "rollouts": c.rollouts, "model_step": c.model_step, "model_terminate": c.model_terminate,
            **({"true_env_sim": resolve_true_env_sim(c.true_env_sim)} if v.rollouts == "true_env" else {}),
            "wall_s": round(wall + (method.get("earlier_processes_wall_s") or 0.0), 1),
            "wall_phases_s": wall_phases(t_start, clock, method), "device": device_name(),
            **resumed_record(method),
            "reference_returns": ref_record,
            **data_record,
            "command": " ".join(sys.argv), "commit": commit,
            "results": res,
        }
        if multi:
            summary["batch"] = {"dir": batch_dir, "cells": run_dirs, "lanes": S,
                                "note": "wall_s is the whole batch's (all its cells ran as lanes of one computation)"}
            take = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(x)[jnp.asarray(idx)], tree)  # noqa: E731
            for name, key, tree in (("bc_policy", "policy", bc_params),
                                    ("final_policy", "policy", final_policy if v.own_policy else None),
                                    ("models", "models", batch_models)):
                if tree is not None:
                    if os.path.exists(os.path.join(rd, name)):
                        shutil.rmtree(os.path.join(rd, name))
                    save_tree(os.path.join(rd, name), {key: take(tree)})
        atomic_write_json(os.path.join(rd, "summary.json"), summary)
        print_table(summary)
        summaries.append(summary)
    return summaries


def resumed_record(main: dict) -> dict:
    """For a run trained by more than one process (``--resume``): ``{"resumed": {segments,
    devices, note}}`` (``wall_s`` then sums every process's; ``device`` is the last one's); {}
    for a run trained in one go."""
    segs = main.get("train_segments") or []
    if len(segs) < 2:
        return {}
    unrecorded = sum(s["process_wall_s"] is None for s in segs)
    return {"resumed": {"segments": len(segs), "devices": sorted({s["device"] for s in segs}),
                        "note": "trained by several processes (train_segments in the results): wall_s sums their "
                                "wall times (earlier ones from model preparation to their last checkpoint), "
                                "device is the last one's" + (
                                    f"; {unrecorded} earlier process(es) without a recorded wall time add nothing"
                                    if unrecorded else "")}}


def wall_phases(t_start: float, clock: dict, main: dict) -> dict:
    """Where this process's ``wall_s`` went, in seconds: loading the data, setting up, BC
    (training and evaluation; 0 where the method has none) and the method after it; for a
    model-based method that last part split into the preparation (model fits or cache loads,
    U_ref, the epoch's data), the training loop (compiles included; ``of_which_chunk_evals``:
    the true-env evaluations after its chunks), the final evaluation and the rest. ``clock``:
    phase -> time it ended, in order."""
    phases, t = {}, t_start
    for name, end in clock.items():
        phases[name], t = end - t, end
    parts = {"prepare": main.get("prepare_wall_s"), "train_loop": main.get("train_loop_wall_s"),
             "final_eval": main.get("final_eval_wall_s")}
    if all(v is not None for v in parts.values()):
        method = phases.pop("method")
        phases.update(parts, of_which_chunk_evals=main.get("chunk_eval_wall_s"),
                      method_rest=method - sum(parts.values()))
    return {k: round(v, 1) for k, v in phases.items()}


def train_weighted(cfg: TrainConfig, work_dir: str, behaviour, subsets, ac, evaluate, ref, S: int, say):
    """A dataset-only weighted-BC method (``cfg.algo``'s ``Variant.weighting``) for every lane,
    vmapped, with the same step budget and final evaluation as BC: (result, policy params).
    The policy is saved to ``work_dir/final_policy`` before it is evaluated (``dataset_policy``)."""
    from mboil_jax.method.weighted_bc import lanes_training

    training = lanes_training(ac, variant(cfg.algo).weighting, subsets, cfg.seeds, behaviour, cfg.bc_steps)
    res, params = train_then_evaluate(work_dir, cfg.algo, "final_policy", training, evaluate, ref, S)
    say(f"{cfg.algo}: normalised score {np.mean(res['scores']):.3f} +- {np.std(res['scores']):.3f} "
        f"({res['wall_s']:.0f} s)")
    return res, params


def print_table(summary: dict) -> None:
    res = summary["results"]
    seeds = summary["seeds"]
    algos = [k for k in (*POLICY_TRAINING, "bc") if k in res]
    print("\n" + " | ".join(["seed"] + algos))
    for i, s in enumerate(seeds):
        print(" | ".join([str(s)] + [f"{res[a]['scores'][i]:.3f}" for a in algos]))
    print(" | ".join(["mean+-std"] + [f"{np.mean(res[a]['scores']):.3f}+-{np.std(res[a]['scores']):.3f}" for a in algos]))
    print(f"wall {summary['wall_s']:.0f} s on {summary['device']}")


def main(argv=None) -> None:
    import tyro

    cfg = tyro.cli(TrainConfig, args=argv)
    run_cli(lambda: run(cfg))


def run_cli(fn) -> None:
    """Runs ``fn()`` for a command line: bad input exits 2, a numerical fault 3, each
    with a one-line message and no traceback."""
    try:
        fn()
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except FloatingPointError as e:
        print(f"error: numerical fault: {e}", file=sys.stderr)
        sys.exit(3)
    except RunFault as e:
        print(f"error: run stopped: {e}", file=sys.stderr)
        sys.exit(3)


if __name__ == "__main__":
    main()
