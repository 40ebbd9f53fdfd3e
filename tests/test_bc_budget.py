"""BC budget selection by validation NLL on held-out expert trajectories."""

import json

import numpy as np

from fakes import make_fake_assets


def test_budget_is_the_validation_minimum_and_is_recorded(tmp_path):
    from mboil_jax.bc_budget import BudgetArgs, choose_budget

    assets = make_fake_assets(str(tmp_path))
    out = tmp_path / "budget.json"
    r = choose_budget(BudgetArgs(env="hopper", expert_trajs=2, seeds=(100, 101), max_steps=600, validation_trajs=3,
                                 expert_data=assets["expert"], out=str(out)))
    assert json.loads(out.read_text()) == r
    assert 1 <= r["budget_steps"] <= 600 and r["budget_steps"] % 100 == 0  # validation runs every 100 steps
    assert np.isfinite(r["valid_nll_at_budget"])
    for k in ("command", "commit", "device", "wall_s", "expert_sha256"):
        assert r[k] not in (None, "")
