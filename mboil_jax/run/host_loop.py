"""The host loop of a model-based run: jitted chunks of epochs, true-env evaluation,
logs and checkpoints per chunk, Ctrl-C / NaN / resume handling, the final evaluation."""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from mboil_jax.errors import RunFault
from mboil_jax.method.variants import variant
from mboil_jax.run.epoch_data import prepare_model_based
from mboil_jax.run.lane_models import FLAT_U
from mboil_jax.util.io import atomic_write_json


def run_model_based(cfg, run_dir, expert, behaviour, subsets, ac, act_fn, ref, task, say, init_policy=None,
                    labels=None, start_modes=None):
    """Algorithm 2 and its model-based variants: one code path, chosen by ``cfg.algo``.
    ``cfg.seeds`` holds one seed per lane (``subsets``); ``labels`` name the lanes in the
    logs (default: the seeds). ``init_policy``: stacked per-lane policy parameters to
    start from (``--policy-init bc``); ``start_modes``: each lane's start-state mode (default
    ``cfg.start_states``). Returns (result dict, final stacked policy)."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.method.algorithms import PER_SEED_AXES, epoch_keys, make_chunk_fn
    from mboil_jax.run.checkpoint import Checkpointer
    from mboil_jax.run.evaluate import evaluate_seeds, normalise
    from mboil_jax.run.logs import RunLogger
    from mboil_jax.run.sharding import seed_mesh, shard_epoch_data, shard_seeds

    seeds = list(cfg.seeds)
    S = len(seeds)
    t_prep = time.time()
    algo, data, fit_infos = prepare_model_based(cfg, expert, behaviour, subsets, ac, task, say, run_dir,
                                                start_modes=start_modes)
    prep_wall = time.time() - t_prep
    seed_keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))
    mesh = seed_mesh(S)
    states = jax.vmap(algo.init)(seed_keys)
    if init_policy is not None:
        states = states.replace(policy=init_policy, policy_opt=jax.vmap(algo.policy_opt.init)(init_policy))
    states = shard_seeds(states, mesh)
    data = shard_epoch_data(data, mesh, PER_SEED_AXES)
    if mesh.size > 1:
        say(f"seeds sharded over {mesh.size} devices")
    run_chunk = make_chunk_fn(algo)
    ckpt = Checkpointer(run_dir)
    evals_path = os.path.join(run_dir, "evals.json")
    evals: list[dict] = []
    last_u = None
    epoch = 0
    if cfg.resume and ckpt.latest_step() is not None:
        restored = restore_newest_readable(ckpt, {"states": states, "epoch": jnp.zeros((), jnp.int32)}, say)
        states, epoch = shard_seeds(restored["states"], mesh), int(restored["epoch"])
        if os.path.exists(evals_path):
            with open(evals_path) as f:
                evals = [e for e in json.load(f) if e["epoch"] <= epoch]
        say(f"resumed from {ckpt.dir} at epoch {epoch}")
    segments = TrainSegments(run_dir, epoch, t_prep)
    logger = RunLogger(run_dir, labels or seeds, resume_epoch=epoch)
    from tqdm import tqdm

    bar = tqdm(total=cfg.epochs, initial=epoch, desc=f"{cfg.algo} {cfg.env}", disable=not cfg.progress, file=sys.stdout)
    t_loop = time.time()
    # Ctrl-C stops once the last finished chunk's evaluation and checkpoint are written (the
    # chunk in flight, run_chunks, is dropped; a second Ctrl-C interrupts at once): an interrupt
    # never lands inside a checkpoint save.
    stop = {"requested": False}
    chunk_eval_wall = 0.0

    def on_sigint(signum, frame):
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        print("\ninterrupt: stopping after this chunk (Ctrl-C again to stop now)", flush=True)

    import signal

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        def after_chunk(epoch, n, states, metrics):
            nonlocal last_u, chunk_eval_wall
            last_u = metrics["uncertainty_mean"].mean(1)  # per seed, mean over the chunk's epochs
            t_eval = time.time()
            rets = evaluate_seeds(cfg.env, act_fn, states.policy, S, cfg.eval_episodes, seed=epoch)
            chunk_eval_wall += time.time() - t_eval
            scores = normalise(rets.mean(1), ref)
            evals.append({"epoch": epoch, "scores": scores.tolist(), "returns": rets.mean(1).tolist()})
            logger.log_chunk(epoch - n, metrics, scores)
            try:
                ckpt.save(epoch, {"states": states, "epoch": jnp.asarray(epoch, jnp.int32)})
            except OSError as e:
                raise RunFault(f"the checkpoint at epoch {epoch} could not be written to {ckpt.dir} ({e}); the "
                               f"checkpoint at epoch {ckpt.latest_step()} is kept: fix the cause (e.g. free disk "
                               "space) and continue with --resume") from None
            atomic_write_json(evals_path, evals)
            segments.reached(epoch, time.time() - t_loop)
            bar.update(n)
            if not cfg.progress:  # one line per chunk instead of the bar
                print(f"{cfg.algo} {cfg.env}: epoch {epoch}/{cfg.epochs}, score {scores.mean():.3f} +- {scores.std():.3f}"
                      f", U {metrics['uncertainty_mean'][:, -1].mean():.3f}, {time.time() - t_loop:.0f} s", flush=True)
            bar.set_postfix(score=f"{scores.mean():.3f}+-{scores.std():.3f}", U=f"{metrics['uncertainty_mean'][:, -1].mean():.3f}")

        states, epoch = run_chunks(run_chunk, states, data, lambda e, n: shard_seeds(epoch_keys(seed_keys, e, n), mesh),
                                   epoch, cfg.epochs, cfg.chunk_epochs, after_chunk,
                                   should_stop=lambda: stop["requested"],
                                   fault_note=lambda: f"; the last good checkpoint (epoch {ckpt.latest_step()}) is kept")
    except RunFault:
        bar.close()
        logger.close()
        signal.signal(signal.SIGINT, previous)
        raise
    except KeyboardInterrupt:
        bar.close()
        logger.close()
        say(f"interrupted: the checkpoint at epoch {ckpt.latest_step()} is kept; continue with --resume")
        ckpt.close()
        signal.signal(signal.SIGINT, previous)
        raise SystemExit(130)
    signal.signal(signal.SIGINT, previous)
    bar.close()
    logger.close()
    ckpt.close()
    loop_wall = time.time() - t_loop
    t_eval = time.time()
    rets = evaluate_seeds(cfg.env, act_fn, states.policy, S, cfg.final_eval_episodes, seed=99_991)
    final_eval_wall = time.time() - t_eval
    scores = normalise(rets.mean(1), ref)
    signal = penalty_signal(last_u, fit_infos) if variant(cfg.algo).penalised else None
    if signal and not signal["tracks_state"]:
        say(f"warning: {signal['note']}")
    return {"scores": scores.tolist(), "returns": rets.mean(1).tolist(), "eval_episodes": cfg.final_eval_episodes,
            "model_fits": fit_infos, "train_loop_wall_s": round(loop_wall, 1), "evals": evals,
            "prepare_wall_s": round(prep_wall, 1), "chunk_eval_wall_s": round(chunk_eval_wall, 1),
            "final_eval_wall_s": round(final_eval_wall, 1), "train_segments": segments.all(),
            "earlier_processes_wall_s": segments.earlier_wall_s(),
            "uncertainty_mean": None if last_u is None else last_u.tolist(), "penalty_signal": signal}, states.policy


class TrainSegments:
    """Which process trained which epochs of a run, kept in ``run_dir/train_segments.json``
    (one entry per process: ``epochs`` [first, last], ``device``, ``loop_wall_s`` and
    ``process_wall_s``, its wall time from model preparation to its last checkpoint). A resumed
    run keeps the earlier processes' entries up to the checkpoint it resumed from, so a run
    continued on another machine says where its epochs ran and what they cost in all."""

    FILE = "train_segments.json"

    def __init__(self, run_dir: str, epoch: int, t_start: float):
        from mboil_jax.util.provenance import device_name

        self.path = os.path.join(run_dir, self.FILE)
        earlier = []
        if epoch > 0 and os.path.exists(self.path):
            with open(self.path) as f:
                earlier = [s for s in json.load(f) if s["epochs"][1] <= epoch]
        if epoch > 0 and (not earlier or earlier[-1]["epochs"][1] != epoch):
            # a checkpoint written before segments were recorded
            earlier.append({"epochs": [earlier[-1]["epochs"][1] if earlier else 0, epoch], "device": "not recorded",
                            "loop_wall_s": None, "process_wall_s": None})
        self.earlier, self.t_start = earlier, t_start
        self.current = {"epochs": [epoch, epoch], "device": device_name(), "loop_wall_s": 0.0, "process_wall_s": 0.0}

    def reached(self, epoch: int, loop_wall_s: float) -> None:
        """After the checkpoint at ``epoch``: this process's entry, written with the earlier ones."""
        self.current.update(epochs=[self.current["epochs"][0], epoch], loop_wall_s=round(loop_wall_s, 1),
                            process_wall_s=round(time.time() - self.t_start, 1))
        atomic_write_json(self.path, self.all())

    def all(self) -> list[dict]:
        return [*self.earlier, dict(self.current)]

    def earlier_wall_s(self) -> float:
        """The earlier processes' recorded wall time in all (an entry without one adds nothing)."""
        return round(float(sum(s["process_wall_s"] or 0.0 for s in self.earlier)), 1)


def run_chunks(run_chunk, states, data, keys_for, epoch: int, epochs: int, chunk_epochs: int, progress_fn,
               should_stop=lambda: False, fault_note=lambda: ""):
    """Runs ``run_chunk(states, data, keys_for(epoch, n))`` (``algorithms.make_chunk_fn``) for
    chunks of ``chunk_epochs`` until ``epochs``, calling ``progress_fn(epoch, n, states,
    metrics)`` after each (as Brax's ``progress_fn``; ``metrics`` as numpy ``[S, n]``). A chunk
    whose metrics, policy or discriminator parameters are not finite raises
    ``FloatingPointError`` (naming the epoch, then ``fault_note()``) before anything of it is
    kept; ``should_stop()`` true after a chunk's ``progress_fn`` raises ``KeyboardInterrupt``.
    Returns ``(states, epoch)``.

    Pipelined: the next chunk is dispatched (JAX runs it asynchronously) before
    ``progress_fn`` of the one just checked, so the host's work after a chunk (true-env
    evaluation, logs, checkpoint) overlaps the accelerator's next chunk. The chunks computed
    are the same as one after the other; a stop or fault leaves the last checked chunk's
    ``progress_fn`` done and drops the chunk in flight."""
    import jax

    def checked(new_states, metrics, start, n):
        metrics = jax.tree_util.tree_map(np.asarray, metrics)  # waits for the chunk
        bad = [k for k, v in metrics.items() if not np.all(np.isfinite(v))]
        bad_params = [name for name, tree in (("policy parameters", new_states.policy),
                                              ("discriminator parameters", new_states.disc))
                      if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(tree))]
        if bad or bad_params:
            e_bad = start + int(np.argmax(~np.isfinite(metrics[bad[0]]).any(0))) if bad else start + n - 1
            raise FloatingPointError(f"non-finite {bad + bad_params} at epoch {e_bad}{fault_note()}")
        return metrics

    done = None  # (epoch, n, states, metrics) of the last checked chunk, its progress_fn not yet called
    while epoch < epochs:
        n = min(chunk_epochs, epochs - epoch)
        in_flight = run_chunk(states, data, keys_for(epoch, n))
        if done is not None:
            progress_fn(*done)
            done = None
            if should_stop():
                raise KeyboardInterrupt
        metrics = checked(*in_flight, epoch, n)
        states = in_flight[0]
        epoch += n
        done = (epoch, n, states, metrics)
    if done is not None:
        progress_fn(*done)
    return states, epoch


def penalty_signal(last_u, fit_infos) -> dict | None:
    """Does the penalty carry information? Per lane, the mean U along the last chunk's rollouts
    over U_ref (U's mean on the model's own training data): a ratio within 1% of 1 in every
    lane, with U nearly constant on the training data, means U did not tell the policy's
    states from the data's."""
    if last_u is None or not fit_infos or any("penalty_ref" not in f for f in fit_infos):
        return None
    ratio = [float(u) / f["penalty_ref"] for u, f in zip(last_u, fit_infos)]
    spread = [f.get("penalty_ref_p90_p10") for f in fit_infos]
    tracks = any(abs(r - 1.0) > 0.01 for r in ratio)
    note = ("U along the rollouts differs from U_ref by more than 1% in at least one lane" if tracks else
            "U along the training rollouts equals U_ref within 1% in every lane"
            + (f" and is nearly constant on the training data (p90/p10 {min(x for x in spread if x):.4f})"
               if all(spread) and min(spread) < FLAT_U else
               ": the policy stays where the model's uncertainty is as on its training data"))
    return {"u_over_ref": ratio, "ref_p90_p10": spread, "tracks_state": tracks, "note": note}


def restore_newest_readable(ckpt, like, say):
    """The newest checkpoint that restores; an unreadable one (truncated or corrupted files)
    is skipped with a warning naming it. ``RunFault`` if none restores."""
    steps = ckpt.all_steps()
    for step in steps:
        try:
            return ckpt.restore(like, step=step)
        except Exception as e:  # orbax / tensorstore raise several types for damaged files
            where = ckpt.set_aside(step)
            say(f"warning: the checkpoint at epoch {step} cannot be read ({type(e).__name__}: {str(e)[:200]}); "
                f"moved to {where}, trying the one before it")
    raise RunFault(f"--resume: none of the checkpoints {steps} in {ckpt.dir} can be read; start again with --overwrite")
