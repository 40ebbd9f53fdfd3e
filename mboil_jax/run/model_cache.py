"""The model cache: fitted dynamics models on disk, keyed by what determines the fit.

A model's tag hashes the exact data it is fitted on (content checksum), the fit's settings
(``DynamicsConfig`` without the fields that only change how a fitted model is used), the
key seed and, for a fine-tune, the tag of the model it starts from and its epoch budget.
Models are saved beside their path and renamed into place, their info file last, so runs
sharing the cache (concurrent processes on one machine) never read a half-written model.

* ``fit_or_load(dyn, data, seed, cache_dir, ...)``: one model.
  A fit cut off midway resumes from its last snapshot (``PartialFit``, ``model_<tag>.partial``:
  written at most once a minute) and ends as the uninterrupted fit would; likewise the lanes
  (``lanes_<hash of their tags>.partial``).
* ``finetune_or_load_lanes(dyn, shared, subsets, seed, cache_dir, base, base_tag, ...)``: the
  fine-tunes of ``base`` on ``shared + subset`` for several subsets, the missing ones fitted
  as lanes of one computation (``Dynamics.fit_lanes``).

Runs on one machine that need the same fit at once fit it once: the first holds
``<name>.lock`` (``fit_lock``) while it fits, the others wait for it and load its model.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import os
import shutil
import time

from mboil_jax.method.dynamics import FitSnapshots
from mboil_jax.util.io import atomic_write_json

PREDICTION_ONLY = ("penalty", "step_mode", "terminate")
"""``DynamicsConfig`` fields that do not change a fit: runs that differ only in them share
one cached model"""


def model_tag(dyn, data_ds, key_seed: int, init_tag: str | None = None, max_epochs: int | None = None,
              own_rows: int = 0) -> str:
    fit_cfg = dataclasses.asdict(dyn.config)
    if own_rows and fit_cfg.get("own_batch_frac"):  # a stratified fit: its split depends on the own rows
        fit_cfg["own_rows"] = own_rows
    else:  # pooled: the same fit (and tag) as before the field existed
        fit_cfg.pop("own_batch_frac", None)
    for name in PREDICTION_ONLY:  # how a fitted model is used, not how it is fitted
        fit_cfg.pop(name)
    if not fit_cfg.get("min_steps_per_epoch"):  # unset: the same tag as before the field existed
        fit_cfg.pop("min_steps_per_epoch", None)
    for name, first in (("logvar_max", 0.5), ("logvar_min", -10.0), ("lr_schedule", "constant"),
                        ("lr_final_frac", 0.0), ("lr_warmup_steps", 0)):  # likewise, at their first value
        if fit_cfg.get(name) == first:
            fit_cfg.pop(name)
    return hashlib.sha256((data_ds.checksum() + json.dumps(fit_cfg, sort_keys=True) + str(key_seed)
                           + (f"|finetune:{init_tag}:{max_epochs}" if init_tag is not None else "")
                           ).encode()).hexdigest()[:20]


def template(dyn):
    """An ``EnsembleModel`` of ``dyn``'s shapes (restore target)."""
    import jax
    import jax.numpy as jnp

    from mboil_jax.method.dynamics import EnsembleModel, Normaliser

    params = dyn.init_params(jax.random.PRNGKey(0))
    d, a, k = dyn.obs_size, dyn.act_size, dyn.config.num_members
    norm = Normaliser(jnp.zeros(d + a), jnp.zeros(d + a), jnp.zeros(d), jnp.zeros(d))
    return EnsembleModel(params, norm, jnp.zeros(dyn.config.num_elites, jnp.int32), jnp.zeros(k))


def load(dyn, cache_dir: str, tag: str, log=print):
    """``(model, info)`` from the cache, or None (a model without its info file is removed:
    its save was interrupted)."""
    from mboil_jax.run import checkpoint

    path = os.path.join(cache_dir, f"model_{tag}")
    if os.path.exists(path) and os.path.exists(path + ".json"):
        model = checkpoint.load_tree(path, template(dyn))
        with open(path + ".json") as f:
            info = json.load(f)
        log(f"loaded cached dynamics model {path}")
        return model, dict(info, tag=tag)
    if os.path.exists(path):
        shutil.rmtree(path)
    return None


def save(cache_dir: str, tag: str, model, info: dict, log=print) -> None:
    """Saves beside the path and renames into place; if another run saved this fit first,
    its files stay and this run keeps its own (identically configured) fit in memory."""
    from mboil_jax.run import checkpoint

    path = os.path.join(cache_dir, f"model_{tag}")
    tmp = f"{path}.tmp-{os.getpid()}"
    if os.path.exists(tmp):
        shutil.rmtree(tmp)
    checkpoint.save_tree(tmp, model)
    try:
        os.rename(tmp, path)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        log(f"dynamics model {path} was saved by another run meanwhile; kept it, using this run's fit")
    else:
        atomic_write_json(path + ".json", info)  # written last: a model without its info is refitted


@contextlib.contextmanager
def fit_lock(cache_dir: str, name: str, log=print):
    """Holds ``cache_dir/<name>.lock`` (an exclusive ``flock``, released when the process ends,
    however it ends) for the block; a run that finds it held says so and waits."""
    os.makedirs(cache_dir, exist_ok=True)
    with open(os.path.join(cache_dir, f"{name}.lock"), "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            t = time.time()
            log(f"another run is fitting {name} in {cache_dir}; waiting for it")
            fcntl.flock(f, fcntl.LOCK_EX)
            log(f"waited {time.time() - t:.0f} s for {name}")
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class PartialFit(FitSnapshots):
    """A fit's progress on disk: the ``FitCarry`` in an orbax folder at ``path`` and its
    epochs' history and ``segments`` in ``path.json`` (written last, removed first: a folder
    without it is an interrupted write and is ignored). Saved at most every ``every_s`` seconds
    (default ``EVERY_S``). A snapshot can be resumed on another machine (the cache folder
    copied there); ``segments()`` says which machine ran which epochs."""

    EVERY_S = 60.0

    def __init__(self, path: str, every_s: float | None = None, log=print):
        self.path, self.log = path, log
        self.every_s = self.EVERY_S if every_s is None else every_s
        self.last = self.started = time.time()
        self.earlier: list[dict] = []  # the segments of the processes before this one
        self.first_epoch = self.end_epoch = 0  # this process's epochs: [first_epoch, end_epoch)

    def segments(self) -> list[dict]:
        """Where the fit's epochs ran, in order: ``{"epochs": [first, end), "device", "wall_s"}``
        per process (epochs of a snapshot written before segments were recorded: device
        "not recorded")."""
        from mboil_jax.util.provenance import device_name

        own = {"epochs": [self.first_epoch, self.end_epoch], "device": device_name(),
               "wall_s": round(time.time() - self.started, 1)}
        return self.earlier + ([own] if self.end_epoch > self.first_epoch else [])

    def restore(self, like):
        from mboil_jax.run import checkpoint

        if not (os.path.exists(self.path) and os.path.exists(self.path + ".json")):
            return None
        try:
            carry = checkpoint.load_tree(self.path, like)
            with open(self.path + ".json") as f:
                saved = json.load(f)
            history = saved["history"]
        except Exception as e:  # another shape or format (e.g. written by other code): fit afresh
            self.log(f"could not resume the dynamics fit from {self.path} ({type(e).__name__}: {e}); fitting afresh")
            self.clear()
            return None
        self.first_epoch = self.end_epoch = int(carry.next_epoch)
        self.earlier = saved.get("segments") or [{"epochs": [0, self.first_epoch], "device": "not recorded"}]
        self.log(f"resuming the dynamics fit from {self.path} after epoch {self.first_epoch}")
        return carry, history

    def save(self, carry, history: list[dict]) -> None:
        from mboil_jax.run import checkpoint

        self.end_epoch = int(carry.next_epoch)
        if time.time() - self.last < self.every_s:
            return
        tmp = f"{self.path}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        checkpoint.save_tree(tmp, carry)
        self.clear()
        try:
            os.rename(tmp, self.path)
        except OSError:  # another run fitting the same model renamed its snapshot in meanwhile
            shutil.rmtree(tmp, ignore_errors=True)
            return
        atomic_write_json(self.path + ".json", {"history": history, "segments": self.segments()})
        self.last = time.time()

    def clear(self) -> None:
        if os.path.exists(self.path + ".json"):
            os.remove(self.path + ".json")
        shutil.rmtree(self.path, ignore_errors=True)


def fit_or_load(dyn, data_ds, key_seed: int, cache_dir: str, progress: bool, log=print, init=None,
                init_tag: str = "", max_epochs: int | None = None, own_rows: int = 0):
    """Fits T_l on ``data_ds`` (from ``init`` for a fine-tune; its last ``own_rows`` rows the
    run's own, ``Dynamics.fit``) or loads the cached fit; the info dict carries the model's
    ``tag``."""
    tag = model_tag(dyn, data_ds, key_seed, init_tag if init is not None else None, max_epochs, own_rows)
    hit = load(dyn, cache_dir, tag, log)
    if hit is not None:
        return hit
    with fit_lock(cache_dir, f"model_{tag}", log):  # another run may have fitted it while this one waited
        return load(dyn, cache_dir, tag, log) or fit_and_save(dyn, data_ds, key_seed, cache_dir, tag, progress, log,
                                                            init, max_epochs, own_rows)


def fit_and_save(dyn, data_ds, key_seed, cache_dir, tag, progress, log, init, max_epochs, own_rows):
    """``fit_or_load``'s fit (not cached under ``tag``): fitted, saved, returned with its tag."""
    import jax

    from mboil_jax.method.dynamics import Transitions

    t = time.time()
    trans = Transitions(data_ds.observations, data_ds.actions, data_ds.next_observations)
    partial = PartialFit(os.path.join(cache_dir, f"model_{tag}.partial"), log=log)
    model, info = dyn.fit(trans, jax.random.PRNGKey(key_seed), progress=progress, init=init, max_epochs=max_epochs,
                          own_rows=own_rows, snapshots=partial)
    info["fit_wall_s"] = round(time.time() - t, 1)  # this process's part, for a resumed fit
    info["fit_segments"] = partial.segments()  # which machine ran which epochs
    info["data_sha256"] = data_ds.checksum()
    save(cache_dir, tag, model, info, log)
    partial.clear()
    return model, dict(info, tag=tag)


def finetune_or_load_lanes(dyn, shared_ds, subsets, key_seed: int, cache_dir: str, base, base_tag: str,
                           max_epochs: int | None, progress: bool, log=print) -> list:
    """The fine-tunes of ``base`` on ``concat(shared_ds, subset)`` for every dataset in
    ``subsets`` (cached under the same tags as ``fit_or_load`` gives them); the ones not
    cached are fitted together by ``Dynamics.fit_lanes`` (their ``fit_wall_s`` is the
    lanes' common wall time, ``lanes`` how many shared it)."""
    from mboil_jax.data.schema import concat

    fit_sets = [concat([shared_ds, s]) for s in subsets]
    tags = [model_tag(dyn, ds, key_seed, base_tag, max_epochs, len(s.observations)) for ds, s in zip(fit_sets, subsets)]
    out = [load(dyn, cache_dir, t, log) for t in tags]
    missing = [i for i, o in enumerate(out) if o is None]
    if not missing:
        return out
    with fit_lock(cache_dir, f"lanes_{lanes_tag([tags[i] for i in missing])}", log):
        for i in missing:  # another run may have fitted them while this one waited
            out[i] = load(dyn, cache_dir, tags[i], log)
        missing = [i for i, o in enumerate(out) if o is None]
        if missing:
            fitted = fit_lanes_and_save(dyn, shared_ds, [subsets[i] for i in missing], [fit_sets[i] for i in missing],
                                        [tags[i] for i in missing], key_seed, cache_dir, base, max_epochs, progress, log)
            for i, hit in zip(missing, fitted):
                out[i] = hit
    return out


def lanes_tag(tags: list[str]) -> str:
    """The cache name of the fine-tunes ``tags`` fitted together (their lock and snapshot)."""
    return hashlib.sha256("|".join(tags).encode()).hexdigest()[:20]


def fit_lanes_and_save(dyn, shared_ds, subsets, fit_sets, tags, key_seed, cache_dir, base, max_epochs, progress,
                       log) -> list:
    """``finetune_or_load_lanes``'s fit of fine-tunes none of which is cached: ``(model, info)``
    per subset, each saved under its tag."""
    import jax

    from mboil_jax.method.dynamics import Transitions

    t = time.time()
    shared = Transitions(shared_ds.observations, shared_ds.actions, shared_ds.next_observations)
    owns = [Transitions(s.observations, s.actions, s.next_observations) for s in subsets]
    partial = PartialFit(os.path.join(cache_dir, f"lanes_{lanes_tag(tags)}.partial"), log=log)
    fitted = dyn.fit_lanes(shared, owns, [jax.random.PRNGKey(key_seed)] * len(subsets), base,
                           max_epochs=max_epochs, progress=progress, snapshots=partial)
    wall, segments = round(time.time() - t, 1), partial.segments()
    out = []
    for (model, info), fit_set, tag in zip(fitted, fit_sets, tags):
        info["fit_wall_s"] = wall
        info["fit_segments"] = segments  # of the lanes' common loop
        info["data_sha256"] = fit_set.checksum()
        save(cache_dir, tag, model, info, log)
        out.append((model, dict(info, tag=tag)))
    partial.clear()
    return out
