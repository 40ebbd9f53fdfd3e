"""The discriminator report's statistics (mboil_jax.run.disc_check) on inputs with a known answer."""

import numpy as np
import pytest
from scipy.stats import norm

from mboil_jax.run.disc_check import Episodes, auc, discriminator_report


def test_auc_is_the_probability_of_ordering_with_ties_counted_half():
    assert auc([2.0, 3.0], [1.0]) == 1.0 and auc([0.0], [1.0, 2.0]) == 0.0
    assert auc([1.0], [1.0]) == 0.5 and auc([1.0, 2.0], [1.0, 0.0]) == pytest.approx(0.875)
    rng = np.random.default_rng(0)
    # two unit Gaussians 2 apart: P(X > Y) = Phi(2 / sqrt 2)
    assert auc(rng.normal(2.0, 1.0, 20_000), rng.normal(0.0, 1.0, 20_000)) == pytest.approx(norm.cdf(2 / 2 ** 0.5), abs=0.01)
    with pytest.raises(ValueError, match="both samples"):
        auc([], [1.0])


def test_report_separates_groups_and_ranks_episodes_by_return():
    """reward(s) = s[:, 0]; each episode's states sit around its own level and its return
    rises with that level, so a working report gives rank correlation 1 and an AUC that
    falls as a group's level approaches the expert's."""
    rng = np.random.default_rng(1)

    def group(levels):
        states = np.concatenate([rng.normal(lv, 0.1, (50, 3)) for lv in levels])
        return Episodes(states, np.repeat(np.arange(len(levels)), 50), 100.0 * np.asarray(levels, float), np.full(len(levels), 50))

    expert = rng.normal(3.0, 0.1, (500, 3))
    rep = discriminator_report(lambda x: np.asarray(x)[:, 0], expert,
                               {"far": group([0.0, 0.5, 1.0]), "near": group([2.8, 2.9, 3.0, 3.1])})
    far, near = rep["groups"]["far"], rep["groups"]["near"]
    assert far["auc_expert_vs_group"] == 1.0 and 0.3 < near["auc_expert_vs_group"] < 0.9
    assert rep["spearman_episode_reward_return"] == pytest.approx(1.0) and rep["episodes"] == 7
    assert far["spearman_within"] == pytest.approx(1.0) and near["return_mean"] == pytest.approx(295.0)
    assert rep["expert_heldout"]["p10"] < rep["expert_heldout"]["p50"] < rep["expert_heldout"]["p90"]
    # a reward that ignores the state's level ranks nothing
    flat = discriminator_report(lambda x: np.zeros(len(x)), expert, {"far": group([0.0, 1.0, 2.0])})
    assert flat["spearman_episode_reward_return"] == 0.0 and flat["groups"]["far"]["auc_expert_vs_group"] == 0.5
