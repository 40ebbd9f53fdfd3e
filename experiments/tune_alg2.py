"""Hyper-parameter sweep for Algorithm 2 on tuning seeds (disjoint from the evaluation seeds).

The grid (penalty coefficient lambda x BC weight) is a vmap axis beside the seeds: lambda
and the BC weight are traced per-run scalars in ``EpochData``, so the whole grid compiles
once and runs as one batched computation. Every run of a seed shares that seed's expert
subset, model, initial parameters and randomness, so grid points are paired comparisons.

    python experiments/tune_alg2.py --env hopper --penalty-coefs 0 0.02 0.05 0.2 --epochs 300

Writes ``--out`` (JSON): per run the evaluation curve, end-of-chunk metrics, and the BC
scores of the same seeds; command, commit, device and wall time.

Resumable: until a policy std finishes, its progress is kept beside ``--out``
(``partial_path``: the curves so far; ``partial_dir``: the lanes' models and a checkpoint of
every chunk). The same command again (after ``--time-budget-s``, an interrupt or a kill)
continues from the newest checkpoint with the same models, so the finished record is the one
an uninterrupted sweep writes; progress of another configuration is refused, not overwritten.
(Per policy std: a sweep of several stops after the one in progress; the same command runs the
ones before it again.)
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import shutil
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


RUN_METRICS = ("uncertainty_mean", "disc_accuracy", "bc_loss", "terminated_frac", "valid_frac", "reward_mean",
               "disc_score_mean", "disc_score_std", "penalty_mean", "penalty_std", "score_penalty_corr",
               "rollout_score_std", "rollout_penalty_std")
"""end-of-chunk training metrics kept per run: U along the model rollouts, the discriminator's
accuracy, the BC loss, the fraction of model rollouts that terminate and of rollout steps
before a termination, the mean PPO reward (score - lambda * U / U_ref), and the per-sample
spread of its two terms (algorithms.reward_term_metrics)"""


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    env: str = "hopper"
    behaviour: str = "w"
    """as the trainer's --behaviour (a grid on n informs n's own lambda: select_penalty.tune_key)"""
    expert_trajs: int = 3
    expert_demos: str = "sampled"
    """as the trainer's --expert-demos (sampled or deterministic)"""
    seeds: tuple[int, ...] = (10, 11, 12)
    """tuning seeds; their expert subsets must be disjoint from those of the evaluation
    seeds 0, 1, 2 (checked: selection is modulo the dataset's trajectory count)"""
    penalty: str = "aleatoric"
    penalty_scale: str = "data"
    """as the trainer's --penalty-scale (data: lambda multiplies U / U_ref)"""
    penalty_coefs: tuple[float, ...] = (0.0, 0.02, 0.05, 0.2)
    bc_coefs: tuple[float, ...] = (2.0,)
    policy_init: str = "bc"
    policy_stds: tuple[float, ...] = (0.6,)
    """each std is a separate compile (the grid above is one vmap axis within it)"""
    preset: str = "paper"
    epochs: int = 300
    eval_every: int = 50
    eval_episodes: int = 10
    model_max_epochs: int | None = None
    model_steps_per_epoch: int | None = None
    model_finetune_epochs: int | None = None
    """as the trainer's --model-finetune-epochs (None: the preset's)"""
    bc_steps: int = 20000
    start_states: str = "behaviour"
    horizon: int = 10
    model_step: str = "sample"
    """as the trainer's --model-step (a separate process per value: it is static)"""
    model_terminate: bool = True
    """as the trainer's --model-terminate / --no-model-terminate"""
    model_finetune_lanes: bool = False
    """as the trainer's --model-finetune-lanes"""
    rollouts: int | None = None
    """as the trainer's --rollouts (None: the preset's)"""
    expert_data: str | None = None
    behaviour_data: str | None = None
    """as the trainer's --expert-data / --behaviour-data (None: the task's cached datasets)"""
    data_dir: str | None = None
    out: str = "experiments/results/tune_alg2.json"
    time_budget_s: float | None = None
    """stop after the first chunk that ends past this many seconds since the process started,
    keeping its progress (the same command again continues from there); leave room for one
    chunk and the final evaluation within any harder limit"""


class SweepStopped(Exception):
    """A sweep stopped before its last epoch (``--time-budget-s`` or an interrupt); its progress is kept."""


def tune_one_std(tc, cfg, expert, behaviour, subsets, std, d, a, ref, progress_path: str | None = None,
                 resume_dir: str | None = None, deadline: float | None = None) -> dict:
    """``ref``: the (random, expert) score references (``evaluate.expert_reference``, as the trainer's).
    ``progress_path``: after every chunk, the evaluation curves so far (``complete: false``; never the
    ``--out`` record, which only a finished sweep writes), so that a sweep stopped early keeps them.
    ``resume_dir``: the lanes' models and a checkpoint per chunk; where it holds one (and
    ``progress_path`` the curves up to it), the sweep continues from there. Raises
    ``SweepStopped`` where a chunk ends past ``deadline`` (``time.time()``) or an interrupt ends it early."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.envs import get_task
    from mboil_jax.method import bc
    from mboil_jax.method.algorithms import epoch_keys, make_chunk_fn, tile_lanes
    from mboil_jax.method.ppo import ActorCritic, PolicyConfig
    from mboil_jax.run import epoch_data
    from mboil_jax.run.evaluate import evaluate_seeds, normalise
    from mboil_jax.run.checkpoint import Checkpointer
    from mboil_jax.run.host_loop import run_chunks
    from mboil_jax.util import provenance
    from mboil_jax.util.io import atomic_write_json

    ac = ActorCritic(d, a, PolicyConfig(std_init=std))
    ckpt = Checkpointer(resume_dir, max_to_keep=1) if resume_dir else None  # the newest chunk's (orbax: complete or absent)
    progress, step = None, None
    if ckpt is not None and ckpt.all_steps():
        progress, step = read_progress(progress_path, tc, cfg, ckpt.all_steps())
    algo, data, fit_infos = epoch_data.prepare_model_based(dataclasses.replace(cfg, resume=progress is not None), expert,
                                                           behaviour, subsets, ac, get_task(cfg.env), print, resume_dir)
    S = len(cfg.seeds)
    grid = list(itertools.product(tc.penalty_coefs, tc.bc_coefs))
    G = len(grid)
    R = G * S  # run r = g * S + i
    tile = lambda x: jnp.concatenate([x] * G)  # noqa: E731
    data = tile_lanes(data, G).replace(  # every per-lane field, whichever the trainer's data carries
        # lambda / U_ref per lane under --penalty-scale data (as the trainer does)
        penalty_coef=jnp.asarray([g[0] / (fit_infos[i]["penalty_ref"] if tc.penalty_scale == "data" else 1.0)
                                  for g in grid for i in range(S)],
                                 jnp.float32),
        bc_coef=jnp.asarray([g[1] for g in grid for _ in range(S)], jnp.float32))

    act_fn = jax.jit(jax.vmap(ac.act_deterministic))
    seed_keys = tile(jax.vmap(jax.random.PRNGKey)(jnp.asarray(cfg.seeds)))
    states = jax.vmap(algo.init)(seed_keys)
    epoch0, wall0 = 0, 0.0
    if progress is not None:  # BC's scores and the policies' start are the first process's
        bc_scores = np.asarray(progress["bc_scores"])
        restored = ckpt.restore({"states": states, "epoch": jnp.zeros((), jnp.int32)}, step)
        states, epoch0, wall0 = restored["states"], int(restored["epoch"]), progress["wall_s"]
        print(f"resumed from {ckpt.dir} at epoch {epoch0} of {tc.epochs}", flush=True)
    else:
        bc_params, _ = bc.train_bc_seeds(ac, subsets, cfg.seeds, tc.bc_steps)  # as the trainer does
        bc_scores = normalise(evaluate_seeds(cfg.env, act_fn, bc_params, S, 50, seed=123).mean(1), ref)
        if tc.policy_init == "bc":
            init = jax.tree_util.tree_map(tile, bc_params)
            states = states.replace(policy=init, policy_opt=jax.vmap(algo.policy_opt.init)(init))
    print(f"bc (tuning seeds {list(cfg.seeds)}): {np.round(bc_scores, 3).tolist()}", flush=True)
    import chex

    chex.clear_trace_counter()  # a new algorithm (another std) is meant to compile once more
    run_chunk = make_chunk_fn(algo)
    curves = [] if progress is None else [c for c in progress["curves"] if c["epoch"] <= epoch0]
    metrics_log = [] if progress is None else [m for m in progress["metrics"] if m["epoch"] <= epoch0]
    t_loop = time.time() - wall0  # the wall time of the sweep's training loop, over its processes
    segments = [] if progress is None else [{**g, "epochs": [g["epochs"][0], min(g["epochs"][1], epoch0)]}
                                            for g in progress["segments"] if g["epochs"][0] < epoch0]
    segments.append({"epochs": [epoch0, epoch0], "wall_s": 0.0, "device": provenance.device_name()})

    def after_chunk(epoch, n, states, m):
        sc = normalise(evaluate_seeds(cfg.env, act_fn, states.policy, R, tc.eval_episodes, seed=epoch).mean(1), ref)
        curves.append({"epoch": epoch, "scores": sc.tolist()})
        metrics_log.append({"epoch": epoch, **{k: np.asarray(v[:, -1]).tolist() for k, v in m.items()}})
        by_g = sc.reshape(G, S).mean(1)
        print(f"std {std} epoch {epoch} ({time.time() - t_loop:.0f} s): " +
              "  ".join(f"lam={g[0]} bc={g[1]}: {s:.3f}" for g, s in zip(grid, by_g)), flush=True)
        segments[-1].update(epochs=[epoch0, epoch], wall_s=round(time.time() - t_start, 1))
        if progress_path:  # the curves first: a stop before the checkpoint is saved resumes from the one before
            atomic_write_json(progress_path, {
                "complete": False, "policy_std": std, "epochs_done": epoch, "epochs": tc.epochs,
                "identity": sweep_identity(tc, cfg),
                "runs": [{"penalty_coef": grid[r // S][0], "bc_coef": grid[r // S][1], "seed": cfg.seeds[r % S]}
                         for r in range(R)],
                "curves": curves, "metrics": metrics_log, "bc_scores": bc_scores.tolist(),
                "segments": segments, "wall_s": time.time() - t_loop})
        if ckpt is not None:
            ckpt.save(epoch, {"states": states, "epoch": jnp.asarray(epoch, jnp.int32)})

    over_budget = lambda: deadline is not None and time.time() >= deadline  # noqa: E731
    t_start = time.time()
    try:
        states, _ = run_chunks(run_chunk, states, data, lambda e, n: epoch_keys(seed_keys, e, n), epoch0, tc.epochs,
                               tc.eval_every, after_chunk, should_stop=over_budget)
    except KeyboardInterrupt:
        done = curves[-1]["epoch"] if curves else epoch0
        raise SweepStopped(f"std {std}: stopped at epoch {done} of {tc.epochs}"
                           + (f" (--time-budget-s {tc.time_budget_s:g})" if over_budget() else " (interrupted)")
                           + f"; progress kept in {progress_path} and {resume_dir}: the same command continues") from None
    finally:
        if ckpt is not None:
            ckpt.close()
    final = normalise(evaluate_seeds(cfg.env, act_fn, states.policy, R, 50, seed=99_991).mean(1), ref)
    runs = [{"policy_std": std, "penalty_coef": grid[r // S][0], "bc_coef": grid[r // S][1], "seed": cfg.seeds[r % S],
             "final_score": float(final[r]), "curve": [c["scores"][r] for c in curves],
             **{k: [ml[k][r] for ml in metrics_log] for k in RUN_METRICS if metrics_log and k in metrics_log[0]}}
            for r in range(R)]
    summary = [{"policy_std": std, "penalty_coef": g[0], "bc_coef": g[1],
                "final_mean": float(final.reshape(G, S)[i].mean()), "final_std": float(final.reshape(G, S)[i].std()),
                "minus_bc_mean": float((final.reshape(G, S)[i] - bc_scores).mean())} for i, g in enumerate(grid)]
    return {"summary": summary, "runs": runs, "model_fits": fit_infos, "bc_scores": bc_scores.tolist(),
            "curves": curves, "train_segments": segments}


def partial_path(out: str, std: float) -> str:
    """Where a sweep's progress at one policy std is kept until that std finishes (``out``
    without ``.json``, then ``.partial_std<std>.json``)."""
    return f"{out.removesuffix('.json')}.partial_std{std:g}.json"


def partial_dir(out: str, std: float) -> str:
    """Beside ``partial_path``: the lanes' models and the newest chunk's checkpoint (a folder)."""
    return f"{out.removesuffix('.json')}.partial_std{std:g}"


def sweep_identity(tc: TuneConfig, cfg) -> dict:
    """What a resumed sweep must share with the one it continues: the sweep's settings but
    where its record goes and how long one process may run, and the trainer's identity."""
    skip = {"out", "time_budget_s"}
    return {"tune": {k: v for k, v in dataclasses.asdict(tc).items() if k not in skip}, "train": cfg.identity()}


def read_progress(path: str | None, tc: TuneConfig, cfg, steps: list[int]) -> tuple[dict, int]:
    """The progress file and the newest of the checkpoints' ``steps`` that its curves reach
    (curves are written before their checkpoint, so they may be one chunk ahead, never behind);
    a clear error where it is missing, of another sweep, or behind every checkpoint."""
    import json

    from mboil_jax.errors import UserError

    if not path or not os.path.exists(path):
        raise UserError(f"{path}: no progress file beside the checkpoints at epochs {steps}; remove the folder "
                        "beside it to start the sweep again")
    with open(path) as f:
        progress = json.load(f)
    ident = json.loads(json.dumps(sweep_identity(tc, cfg)))  # as JSON stores it (tuples as lists)
    if progress.get("identity") != ident:
        theirs = progress.get("identity") or {}
        diff = sorted(k for part in ("tune", "train") for k in set(ident[part]) | set(theirs.get(part, {}))
                      if ident[part].get(k) != theirs.get(part, {}).get(k)) if theirs else ["identity (not recorded)"]
        raise UserError(f"{path}: the progress of another sweep (differs in {diff}); use another --out or remove it "
                        "and the folder beside it")
    reached = [s for s in steps if s <= progress["epochs_done"]]
    if not reached:
        raise UserError(f"{path}: progress to epoch {progress['epochs_done']}, the checkpoints are at epochs {steps}")
    return progress, max(reached)


def main(tc: TuneConfig) -> dict:
    from mboil_jax.data import select_trajectories
    from mboil_jax.run import inputs
    from mboil_jax.run.config import TrainConfig
    from mboil_jax.util import provenance
    from mboil_jax.util.io import atomic_write_json

    t0 = time.time()
    cfg = TrainConfig(env=tc.env, behaviour=tc.behaviour, expert_trajs=tc.expert_trajs, expert_demos=tc.expert_demos, seeds=tc.seeds, penalty=tc.penalty,
                      penalty_scale=tc.penalty_scale, preset=tc.preset,
                      epochs=tc.epochs, model_max_epochs=tc.model_max_epochs, horizon=tc.horizon,
                      model_steps_per_epoch=tc.model_steps_per_epoch, model_finetune_epochs=tc.model_finetune_epochs,
                      start_states=tc.start_states,
                      model_step=tc.model_step, model_terminate=tc.model_terminate, model_finetune_lanes=tc.model_finetune_lanes,
                      expert_data=tc.expert_data, behaviour_data=tc.behaviour_data,
                      **({} if tc.rollouts is None else {"rollouts": tc.rollouts}),
                      data_dir=tc.data_dir, progress=False).resolved()
    from mboil_jax.run.evaluate import expert_reference

    expert, behaviour, expert_path, _ = inputs.load_data(cfg)
    ref, ref_record = expert_reference(cfg.env, expert, expert_path)
    subsets = [select_trajectories(expert, cfg.expert_trajs, s) for s in cfg.seeds]
    d, a = expert.observations.shape[1], expert.actions.shape[1]
    eval_subsets = [tuple(select_trajectories(expert, cfg.expert_trajs, s).meta["selected_episodes"]) for s in (0, 1, 2)]
    overlap = sorted(set(sum(eval_subsets, ())) & set(sum((tuple(x.meta["selected_episodes"]) for x in subsets), ())))
    if overlap:
        print(f"warning: tuning seeds share expert trajectories {overlap} with evaluation seeds 0-2", flush=True)
    results = {}
    os.makedirs(os.path.dirname(os.path.abspath(tc.out)), exist_ok=True)
    for std in tc.policy_stds:  # results are written after each std (a run stopped early keeps them)
        try:
            results[std] = tune_one_std(tc, cfg, expert, behaviour, subsets, std, d, a, ref, partial_path(tc.out, std),
                                        partial_dir(tc.out, std),
                                        None if tc.time_budget_s is None else t0 + tc.time_budget_s)
        except SweepStopped as e:
            print(e, flush=True)
            return {}
        summary = [row for r in results.values() for row in r["summary"]]
        out = {"config": dataclasses.asdict(tc), "train_config": cfg.identity(),
               "bc_scores": {str(k): v["bc_scores"] for k, v in results.items()},
               "eval_epochs": [c["epoch"] for c in results[std]["curves"]], "summary": summary, "reference_returns": ref_record,
               "runs": [row for r in results.values() for row in r["runs"]],
               "model_fits": results[tc.policy_stds[0]]["model_fits"], "expert_trajectory_overlap_with_eval": overlap,
               "train_segments": {str(k): v["train_segments"] for k, v in results.items()},
               **provenance.record(t0, "python experiments/tune_alg2.py")}
        atomic_write_json(tc.out, out)
        if os.path.exists(partial_path(tc.out, std)):
            os.remove(partial_path(tc.out, std))
        shutil.rmtree(partial_dir(tc.out, std), ignore_errors=True)
    for row in summary:
        print(row)
    return out


if __name__ == "__main__":
    import tyro

    sys.exit(0 if main(tyro.cli(TuneConfig)) else 3)  # 3: stopped early, the same command continues
