"""T_l for every lane: fitted, or loaded from the model cache (one shared fit on the
behaviour data, then a fine-tune per expert subset), with each fit's record and U_ref."""

from __future__ import annotations

import os

from mboil_jax.errors import UserError
from mboil_jax.run.fit_reference import quality as fit_quality


def dynamics_config(cfg):
    """The ``DynamicsConfig`` a run's ``TrainConfig`` fits T_l with (a run recorded before
    ``model_min_steps_per_epoch`` existed reads as 0, what it ran with)."""
    from mboil_jax.method.dynamics import DynamicsConfig

    return DynamicsConfig(penalty=cfg.penalty, max_epochs=cfg.model_max_epochs, steps_per_epoch=cfg.model_steps_per_epoch,
                          min_steps_per_epoch=cfg.model_min_steps_per_epoch or 0, step_mode=cfg.model_step,
                          terminate=cfg.model_terminate,
                          logvar_bounds=cfg.model_logvar_bounds, logvar_min=cfg.model_logvar_min,
                          own_batch_frac=cfg.model_finetune_expert_frac, lr=cfg.model_lr, batch_size=cfg.model_batch,
                          lr_schedule=cfg.model_lr_schedule)


def fit_or_load_model(dyn, data_ds, key_seed: int, cache_dir: str, progress: bool, log=print, init=None,
                      init_tag: str = "", max_epochs: int | None = None, own_rows: int = 0):
    """``model_cache.fit_or_load`` with a fit's ``ValueError`` as a ``UserError``."""
    from mboil_jax.run import model_cache

    try:
        return model_cache.fit_or_load(dyn, data_ds, key_seed, cache_dir, progress, log, init, init_tag, max_epochs,
                                       own_rows)
    except ValueError as e:
        raise UserError(f"dynamics fit: {e}") from None


FLAT_U = 1.2
"""U's p90 / p10 on a model's training data below which the trainer warns that the penalty
is (nearly) a constant"""


def penalty_reference(cfg, dyn, model, fit_ds, say=print) -> dict:
    """U_ref of one lane: ``{"penalty_ref", "penalty_ref_p90_p10"}``, the mean (and p90/p10) of
    U on ``model``'s training data ``fit_ds``; warns where U is nearly constant there."""
    ref = dyn.reference_uncertainty(model, fit_ds.observations, fit_ds.actions)
    if ref["p90"] / ref["p10"] < FLAT_U:
        say(f"warning: U ({cfg.penalty}) is nearly constant on the model's own training data (p10 "
            f"{ref['p10']:.5g}, p90 {ref['p90']:.5g}): the penalty will not tell states apart; "
            "`python -m mboil_jax.diagnose` measures whether U tracks the model's error")
    return {"penalty_ref": ref["mean"], "penalty_ref_p90_p10": ref["p90"] / ref["p10"]}


def fit_lane_models(cfg, dyn, behaviour, subsets, say=print):
    """T_l for each lane's expert subset (fitted, or loaded from the model cache): one list
    of ``EnsembleModel`` and one of fit records (epochs, stop reason, holdout MSE, U_ref).
    With behaviour data and ``--model-fit finetune``, one shared fit on the behaviour data,
    then a fine-tune per distinct subset on behaviour + subset."""
    from mboil_jax.data.generate import default_data_dir
    from mboil_jax.data.schema import concat

    cache = os.path.join(cfg.data_dir or default_data_dir(), "models")
    models, fit_infos, seen = [], [], {}
    base = None
    if subsets and behaviour is not None and cfg.model_fit == "finetune":
        # one fit on the behaviour data (shared by every run on it), then per expert subset a
        # short fine-tune on behaviour + that subset: no model sees trajectories its run lacks
        base = fit_or_load_model(dyn, behaviour, 0, cache, cfg.progress, log=say)
        vs_ref = fit_quality(base[1]["holdout_mse_elites"], behaviour.meta, len(behaviour.observations))
        say(f"dynamics: shared fit on the behaviour data: {base[1]['epochs']} epochs ({base[1]['stop']}), holdout MSE "
            f"{base[1]['holdout_mse_elites']:.4f}"
            + ("" if vs_ref is None else f" ({vs_ref['over_reference']:.2f}x the reference full fit of this data, "
               f"{vs_ref['reference_holdout_mse']:.4f}: {vs_ref['reference_fit']})")
            + f"; fine-tuning per expert subset ({cfg.model_finetune_epochs} epochs)")
        base = (base[0], dict(base[1], vs_reference=vs_ref))
    if base is not None and cfg.model_finetune_lanes:
        from mboil_jax.run import model_cache

        distinct = list({tuple(sub.meta["selected_episodes"]): sub for sub in subsets}.items())
        try:
            fitted = model_cache.finetune_or_load_lanes(dyn, behaviour, [sub for _, sub in distinct], 0, cache, base[0],
                                                        base[1]["tag"], cfg.model_finetune_epochs, cfg.progress, say)
        except ValueError as e:
            raise UserError(f"dynamics fit: {e}") from None
        seen.update({key: hit for (key, _), hit in zip(distinct, fitted)})
    for sub in subsets:
        key = tuple(sub.meta["selected_episodes"])
        fit_ds = None  # behaviour + subset, concatenated only where a fit or U_ref needs it
        if key not in seen or "penalty_ref" not in seen[key][1]:
            fit_ds = sub if behaviour is None else concat([behaviour, sub])
        if key not in seen:
            if base is None:
                seen[key] = fit_or_load_model(dyn, fit_ds, 0, cache, cfg.progress, log=say)
            else:
                seen[key] = fit_or_load_model(dyn, fit_ds, 0, cache, cfg.progress, log=say, init=base[0],
                                              init_tag=base[1]["tag"], max_epochs=cfg.model_finetune_epochs,
                                              own_rows=len(sub.observations))
        m, info = seen[key]
        if "penalty_ref" not in info:
            info = dict(info, **penalty_reference(cfg, dyn, m, fit_ds, say))
            seen[key] = (m, info)
        models.append(m)
        rec = {k: info[k] for k in ("epochs", "stop", "holdout_mse_elites", "grad_steps", "lanes", "penalty_ref",
                                    "penalty_ref_p90_p10", "own_batch", "n_holdout_own", "fit_segments") if k in info}
        rec["fit_wall_s"] = info.get("fit_wall_s")
        if base is not None:
            rec["shared_fit"] = {k: base[1].get(k) for k in ("tag", "epochs", "stop", "holdout_mse_elites",
                                                              "grad_steps", "fit_wall_s", "fit_segments", "vs_reference")}
        fit_infos.append(rec)
    return models, fit_infos
