"""The algorithms as data: one frozen ``Variant`` per ``--algo`` value.

Every place that behaves differently per algorithm (config validation, data loading,
epoch-data assembly, the epoch function's knobs, diagnose, the table scripts) reads a field
of the run's ``Variant`` instead of testing its name. Adding an algorithm is one entry here
plus, where it needs one, its loss in ``algorithms.py``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal


@dataclasses.dataclass(frozen=True)
class Variant:
    """What an algorithm does, field by field."""

    name: str
    summary: str
    trains_policy: bool = True
    """False: behavioural cloning is the whole method (no model, no adversarial loop)"""
    rollouts: Literal["model", "true_env"] = "model"
    """where the policy's rollouts run: the learned T_l or the true (MJX) environment"""
    episodes_from_reset: bool = False
    """true-env rollouts only: whole episodes from the env's reset distribution d0 (reset on
    termination, ``--episode-steps`` steps per copy per epoch) instead of ``--horizon``-step
    segments from the start states"""
    disc_input: Literal["state", "state_action"] = "state"
    """what the discriminator sees: states (Algorithm 2) or state-action pairs (Algorithm 1)"""
    reward: Literal["discriminator", "reward_model"] = "discriminator"
    """the policy's reward: the discriminator's score, or a reward model fitted to the
    behaviour data's reward labels"""
    bc_term: bool = True
    """whether the policy loss carries the behavioural-cloning term (weight --bc-coef)"""
    penalised: bool = True
    """whether the reward carries the uncertainty penalty lambda * U (rollouts in T_l only)"""
    behaviour: Literal["optional", "required", "unused"] = "optional"
    """the behaviour data: used when given, required (reward labels), or not loaded"""
    start_states: Literal["behaviour", "expert"] = "behaviour"
    """the tables' start-state distribution for this algorithm"""
    weighting: str | None = None
    """dataset-only weighted BC (a ``weighted_bc.METHODS`` key): a discriminator-weighted BC on
    the expert and behaviour data, no model and no adversarial loop (``trains_policy`` False)"""

    @property
    def own_policy(self) -> bool:
        """Whether the run trains a policy of its own beside BC (its result is ``results[name]``)."""
        return self.trains_policy or self.weighting is not None

    @property
    def fits_model(self) -> bool:
        """Whether the run fits (or loads) T_l."""
        return self.trains_policy and self.rollouts == "model"


VARIANTS: dict[str, Variant] = {v.name: v for v in (
    Variant("alg2", "Algorithm 2: model-based adversarial IL with a state discriminator, the uncertainty "
            "penalty and a BC term"),
    Variant("bc", "behavioural cloning on the expert trajectories", trains_policy=False, bc_term=False,
            penalised=False),
    Variant("advil", "Adversarial IL: Algorithm 2's loop with rollouts in the true env (MJX or C MuJoCo: --true-env-sim; no model, no penalty)",
            rollouts="true_env", penalised=False),
    Variant("advil_episodes", "Adversarial IL as the authors' public code collects it (rollout_real_ppo): whole "
            "episodes in the true env from its reset distribution d0, reset on termination; the same env steps "
            "per epoch as advil (--rollouts x --horizon, as copies of --episode-steps steps)",
            rollouts="true_env", episodes_from_reset=True, penalised=False),
    Variant("alg1", "Algorithm 1: a state-action discriminator, no BC term", disc_input="state_action",
            bc_term=False),
    Variant("alg2_expert", "Algorithm 2 with T_l fitted on the given expert trajectories only, rollouts from "
            "expert states", behaviour="unused", start_states="expert"),
    Variant("offline_rl", "PPO in T_l on a reward model fitted to the behaviour data's reward labels (no expert "
            "data in the reward)", reward="reward_model", bc_term=False, behaviour="required"),
    Variant("dwbc", "DWBC (Xu et al. 2022): BC on expert and behaviour data weighted by a discriminator of "
            "(s, a, log pi)", trains_policy=False, bc_term=False, penalised=False, behaviour="required",
            weighting="dwbc"),
    Variant("demodice", "DemoDICE (Kim et al. 2022): BC on the union weighted by the stationary-distribution "
            "ratio of a KL-regularised dual", trains_policy=False, bc_term=False, penalised=False,
            behaviour="required", weighting="demodice"),
    Variant("iswbc", "ISW-BC (Li et al. 2023): BC on the union weighted by a discriminator's importance "
            "weights d / (1 - d)", trains_policy=False, bc_term=False, penalised=False, behaviour="required",
            weighting="iswbc"),
)}

AlgoName = Literal["alg2", "bc", "advil", "advil_episodes", "alg1", "alg2_expert", "offline_rl", "dwbc", "demodice", "iswbc"]
"""``--algo``'s choices (tests/test_variants.py checks they are ``VARIANTS``' keys)"""

POLICY_TRAINING = tuple(k for k, v in VARIANTS.items() if v.own_policy)
"""the algorithms that train a policy beyond BC (a run's ``results`` has one entry for it)"""


def variant(algo: str) -> Variant:
    """The ``Variant`` named ``algo``; ``ValueError`` naming the choices for an unknown one."""
    if algo not in VARIANTS:
        raise ValueError(f"unknown algorithm {algo!r}: expected one of {sorted(VARIANTS)}")
    return VARIANTS[algo]
