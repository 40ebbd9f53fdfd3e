"""A run's inputs: every flag checked, its run directory prepared, its datasets loaded."""

from __future__ import annotations

import os

from mboil_jax.errors import UserError
from mboil_jax.method.variants import variant
from mboil_jax.run.config import TrainConfig

EXPERT_KIND = {"sampled": "expert", "deterministic": "expert_det"}
"""``--expert-demos`` -> the generated expert dataset's kind (``data.generate``)"""


def validate(cfg: TrainConfig) -> None:
    """Every flag checked (``config.TRAIN_RANGES`` and the rules below) before anything runs."""
    from mboil_jax.run.config import TRAIN_RANGES
    from mboil_jax.util.validation import check

    try:
        check(cfg, TRAIN_RANGES)
    except ValueError as e:
        raise UserError(str(e)) from None
    if not cfg.seeds:
        raise UserError("--seeds needs at least one seed")
    if len(set(cfg.seeds)) != len(cfg.seeds):
        raise UserError(f"--seeds must be distinct, got {list(cfg.seeds)}")
    if cfg.resume and cfg.overwrite:
        raise UserError("--resume and --overwrite exclude each other")
    for p in (cfg.expert_data, cfg.behaviour_data):
        if p is not None and not os.path.exists(p):
            raise UserError(f"dataset file not found: {p}")
    episode_envs(cfg)


def episode_envs(cfg: TrainConfig) -> tuple[int, int]:
    """(env copies, steps per copy) of an epoch of ``--algo advil_episodes``; (0, 0) for the
    other algorithms. ``UserError`` where ``--episode-steps`` does not fit."""
    from mboil_jax.envs.tasks import get_task

    if not variant(cfg.algo).episodes_from_reset:
        if cfg.episode_steps is not None:
            raise UserError(f"--episode-steps applies to --algo advil_episodes only, not --algo {cfg.algo}")
        return 0, 0
    limit = get_task(cfg.env).max_episode_steps
    steps = limit if cfg.episode_steps is None else cfg.episode_steps
    if steps > limit:
        raise UserError(f"--episode-steps must be <= {limit} ({cfg.env}'s episode limit), got {steps}")
    total = cfg.rollouts * cfg.horizon
    if total < steps:
        raise UserError(f"--algo advil_episodes: --rollouts x --horizon ({cfg.rollouts} x {cfg.horizon} = {total} env "
                        f"steps per epoch) must be at least --episode-steps ({steps}), one copy's episode")
    return total // steps, steps


def prepare_run_dir(cfg: TrainConfig) -> str:
    from mboil_jax.run import rundir

    run_dir = cfg.run_dir or cfg.default_run_dir
    rundir.prepare(run_dir, "config.json", cfg.identity(), cfg.resume, cfg.overwrite, TrainConfig.identity_defaults())
    return run_dir


def load_data(cfg: TrainConfig):
    """Expert dataset, behaviour dataset (or None), and their file paths."""
    from mboil_jax.data import DatasetError, load_dataset
    from mboil_jax.data.generate import ensure_dataset

    try:
        if cfg.expert_data:
            expert, expert_path = load_dataset(cfg.expert_data, env=cfg.env), cfg.expert_data
        else:
            expert, expert_path = ensure_dataset(cfg.env, EXPERT_KIND[cfg.expert_demos], None, 0, cfg.data_dir,
                                                 progress=cfg.progress)
        behaviour, behaviour_path = None, None
        v = variant(cfg.algo)
        if v.behaviour == "required" and cfg.behaviour == "none":
            why = "the union it weights" if v.weighting else "its reward labels"
            raise UserError(f"--algo {cfg.algo} needs behaviour data ({why}): pass --behaviour w, n or mix")
        if cfg.behaviour != "none" and v.behaviour != "unused":
            if cfg.behaviour_data:
                behaviour, behaviour_path = load_dataset(cfg.behaviour_data, env=cfg.env), cfg.behaviour_data
            else:
                behaviour, behaviour_path = ensure_dataset(cfg.env, cfg.behaviour, cfg.behaviour_size, 0, cfg.data_dir,
                                                           progress=cfg.progress)
    except DatasetError as e:
        raise UserError(str(e)) from None
    except FileNotFoundError as e:
        raise UserError(str(e)) from None
    if cfg.expert_trajs > expert.num_episodes:
        raise UserError(f"--expert-trajs {cfg.expert_trajs} is more than the {expert.num_episodes} trajectories in "
                        f"the expert dataset {expert_path}")
    return expert, behaviour, expert_path, behaviour_path


DATA_RECORD = "data.json"
"""A run directory's record of the datasets it was started on (paths and content checksums)."""


def check_run_data(run_dir: str, data: dict) -> None:
    """Refuses to continue a run on other data: ``data`` (``expert_data``, ``expert_sha256``,
    ``behaviour_data``, ``behaviour_sha256``) against the run directory's ``data.json`` from
    when the run started (a run copied to a machine that built other datasets, or a dataset
    file replaced). Writes nothing; a directory without the record passes."""
    import json

    path = os.path.join(run_dir, DATA_RECORD)
    if not os.path.exists(path):
        return
    with open(path) as f:
        old = json.load(f)
    for kind in ("expert", "behaviour"):
        was, now = old.get(f"{kind}_sha256"), data.get(f"{kind}_sha256")
        if was != now:
            raise UserError(
                f"run directory {run_dir} was started on {kind} data {str(was)[:12]} ({old.get(f'{kind}_data')}); "
                f"the {kind} data here ({data.get(f'{kind}_data')}) is {str(now)[:12]}: continuing would mix two "
                f"datasets. Bring the run's datasets (--data-dir, --expert-data / --behaviour-data) or start "
                f"again with --overwrite")


def record_run_data(run_dir: str, data: dict) -> None:
    """Writes ``data.json`` (see ``check_run_data``) where the directory has none yet."""
    from mboil_jax.util.io import atomic_write_json

    path = os.path.join(run_dir, DATA_RECORD)
    if not os.path.exists(path):
        atomic_write_json(path, data)
