"""How good a fitted T_l is against the full reference fit of the same data.

``mboil_jax/assets/fit_reference.json`` holds, per task, the final elite holdout MSE
(normalised units) of a fit to early stopping with the default fit settings on the task's
1M-transition ``w`` dataset (written by ``benchmarks/fit_time.py --write-reference``, with
its command, commit and hardware). A run fitting on that same data reports its own holdout
MSE against it, so a capped or short fit is visible in the run log.
"""

from __future__ import annotations

import json
import os

REFERENCE_FILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets",
                              "fit_reference.json")


def load_references(path: str = REFERENCE_FILE) -> dict:
    """``{env: record}``; empty if the file does not exist."""
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return json.load(f)


def reference_for(meta: dict, transitions: int, path: str = REFERENCE_FILE) -> dict | None:
    """The reference fit of the dataset described by ``meta`` (its ``env`` and ``kind``) with
    ``transitions`` rows, or None when no reference fit used that data."""
    ref = load_references(path).get(meta.get("env"))
    if ref is None or ref.get("kind") != meta.get("kind") or ref.get("transitions") != transitions:
        return None
    return ref


def quality(holdout_mse: float, meta: dict, transitions: int, path: str = REFERENCE_FILE) -> dict | None:
    """``{"reference_holdout_mse", "over_reference", "reference_fit"}`` for a fit of the
    reference's data, else None. ``over_reference``: this fit's holdout MSE / the reference's."""
    ref = reference_for(meta, transitions, path)
    if ref is None:
        return None
    return {"reference_holdout_mse": ref["holdout_mse"], "over_reference": holdout_mse / ref["holdout_mse"],
            "reference_fit": f"{ref['epochs']} epochs, {ref['stop']}, {ref['device']}, commit {ref['commit'][:12]}"}
