"""Run configuration: one frozen dataclass parsed by tyro, with presets.

Fields left at ``None`` take their value from the preset (``quick`` or ``paper``);
anything given on the command line wins over the preset.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from mboil_jax.method.variants import AlgoName
from mboil_jax.util.validation import Range

PRESETS: dict[str, dict] = {
    # A fresh 2-core CPU finishes this in well under 30 minutes, data and model fit included.
    "quick": dict(seeds=(0,), epochs=200, model_max_epochs=20, model_steps_per_epoch=250, chunk_epochs=25,
                  model_finetune_epochs=4, model_min_steps_per_epoch=0),
    # The full-length run (GPU, or a long background CPU run). 2000 epochs: at 1000 the
    # evaluation curves still rise on halfcheetah and hopper (experiments/results/training_length.md).
    "paper": dict(seeds=(0, 1, 2), epochs=2000, model_max_epochs=200, model_steps_per_epoch=None, chunk_epochs=50,
                  model_finetune_epochs=10, model_min_steps_per_epoch=1000),
}

# Default lambda per (estimator, penalty scale). With --penalty-scale data, U is divided by
# its mean on the model's own training transitions, so lambda is the penalty per step at
# on-data uncertainty, comparable across tasks; 0.05 is what the raw aleatoric penalty
# (lambda 1.0, tuned on hopper) cost per step along hopper's rollouts, where U was about
# 0.055 state units (walker2d and halfcheetah: about 2, where lambda 1.0 made every reward
# negative and the walker2d policies learnt to fall: experiments/README.md). With
# --penalty-scale none, U is in state units, so lambda belongs to the estimator and the
# task (the paper's public grid {0.05, 0.1, 0.4} was for raw 'disagreement').
DEFAULT_PENALTY_COEF = {("aleatoric", "data"): 0.05, ("disagreement", "data"): 0.05,
                        ("aleatoric_norm", "data"): 0.05, ("disagreement_norm", "data"): 0.05,
                        ("aleatoric", "none"): 1.0, ("disagreement", "none"): 0.1,
                        ("aleatoric_norm", "none"): 0.05, ("disagreement_norm", "none"): 0.05}


NOT_IDENTITY = ("run_dir", "resume", "overwrite", "progress", "data_dir")
"""``TrainConfig`` fields that say where or how a run is shown, not what it computes"""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Train an imitation policy from a few expert trajectories plus behaviour data."""

    env: Literal["hopper", "halfcheetah", "walker2d"] = "hopper"
    algo: AlgoName = "alg2"
    """alg2: Algorithm 2 (model-based adversarial IL + BC); bc: behavioural cloning;
    advil: Algorithm 2's loop with rollouts in the true env (--true-env-sim; no model, no penalty);
    advil_episodes: advil with whole episodes from the env's reset distribution (the authors'
    public variant, --episode-steps); alg1: state-action discriminator, no BC term; alg2_expert: Algorithm 2 with T_l fitted
    on the given expert trajectories only, rollouts from expert states; offline_rl: PPO in
    T_l on a reward model fitted to the behaviour data's reward labels (no expert data).
    Each is a ``variants.Variant``."""
    behaviour: Literal["w", "n", "mix", "none"] = "w"
    """behaviour data: w (slow learner's buffer), n (random policy), mix (the DemoDICE / DWBC
    protocol: 200 expert + 2000 random episodes, disjoint from the demonstrations), none"""
    expert_trajs: int = 3
    """expert trajectories given to the run (1 -> a different one per seed)"""
    expert_data: str | None = None
    """expert dataset file (our .npz format); default: generated from the shipped expert"""
    expert_demos: Literal["sampled", "deterministic"] = "sampled"
    """the generated expert dataset (without --expert-data): sampled = the expert's sampled
    actions, as a SAC demonstrator acts (the paper's demonstrations; dataset kind 'expert');
    deterministic = a = tanh(mean(s)) (kind 'expert_det', the default before 2026-12-16)"""
    behaviour_data: str | None = None
    """behaviour dataset file; default: generated from the shipped policies"""
    behaviour_size: int | None = None
    """transitions in the generated behaviour dataset (default 1M)"""
    seeds: tuple[int, ...] | None = None
    epochs: int | None = None
    horizon: int = 10
    rollouts: int = 5000
    penalty: Literal["aleatoric", "aleatoric_norm", "disagreement", "disagreement_norm"] = "aleatoric"
    """U(s, a) (``dynamics.UNCERTAINTY``): aleatoric = max_i ||sigma_i||_2 (the paper's);
    disagreement = max_i ||mu_i - mean mu||_2 over the elites (the authors' public code);
    _norm: each output dimension in units of its std over the fit's data"""
    penalty_coef: float | None = None
    """lambda; default 0.05 with --penalty-scale data; with none: aleatoric 1.0, disagreement 0.1"""
    penalty_scale: Literal["data", "none"] = "data"
    """data: the penalty is lambda * U(s, a) / U_ref, U_ref the mean of U over (up to 10k of)
    the transitions the lane's model was fitted on (recorded per lane as 'penalty_ref'), so
    lambda means the same on every task; none: lambda * U in state units (the paper's formula)"""
    bc_coef: float = 2.0
    start_states: Literal["behaviour", "expert", "initial", "arbitrary"] = "behaviour"
    episode_steps: int | None = None
    """--algo advil_episodes: the steps each env copy runs per epoch (default: the task's
    1000-step episode limit, whole episodes); the copies are --rollouts x --horizon /
    episode_steps, so an epoch holds as many env steps as advil's"""
    true_env_sim: Literal["auto", "mjx", "mujoco"] = "auto"
    """the simulator of --algo advil / advil_episodes rollouts: mjx (float32 MJX, vmapped on
    the accelerator), mujoco (float64 C MuJoCo on the host's cores, Gymnasium's trajectories,
    the evaluator's simulator) or auto: mujoco where JAX runs on the CPU, else mjx"""
    disc_clip: float = 0.05
    disc_loss: Literal["gail", "ipm"] = "gail"
    preset: Literal["quick", "paper"] = "quick"
    run_dir: str | None = None
    """default: runs/ENV-ALGO-BEHAVIOUR-eN"""
    resume: bool = False
    overwrite: bool = False
    chunk_epochs: int | None = None
    """epochs per jitted chunk (evaluation, logs and a checkpoint after each)"""
    eval_episodes: int = 10
    final_eval_episodes: int = 50
    model_max_epochs: int | None = None
    model_step: Literal["sample", "elite_mean", "ensemble_mean"] = "sample"
    """a model rollout's next state: sample = a random elite's Gaussian sample (MBPO/MOPO,
    the paper's "random sample from the ensemble"); elite_mean = a random elite's mean (the
    authors' public code); ensemble_mean = the mean over elites"""
    model_terminate: bool = True
    """end a model rollout where the task's termination rule holds on the predicted state
    (hopper / walker2d fall rules; halfcheetah never terminates). Off: every rollout runs the
    full horizon, as in the authors' public code. With termination on, a step reward below 0
    (score - lambda * U / U_ref where the discriminator scores low) makes falling the
    return-maximising move"""
    model_logvar_bounds: Literal["fixed", "learned"] = "fixed"
    """T_l's log-variance bounds: fixed at 0.5 / -10 (normalised units; the authors' public
    code never optimises them) or learned with MBPO's 0.01 bound term, which collapses the
    predicted variances onto the bounds in long fits"""
    model_logvar_min: float = -20.0
    """T_l's lower log-variance bound (normalised units). -20, not the authors' -10: on hopper
    the fits to early stopping predict log-variances below -10 for most inputs, so -10 pinned 8
    of 11 output dimensions at the bound (experiments/results/logvar_floor.md)"""
    model_fit: Literal["finetune", "per_subset"] = "finetune"
    """with behaviour data: 'finetune' fits T_l once on the behaviour data (cached, shared by
    every run and seed on that data) and fine-tunes it per expert subset on behaviour +
    subset; 'per_subset' fits every subset's model from scratch"""
    model_finetune_epochs: int | None = None
    model_finetune_expert_frac: float = 0.0
    """fine-tune on behaviour + expert subset: the share of every minibatch drawn from the
    subset's rows, which also get a holdout of their own for early stopping (stratified;
    ``DynamicsConfig.own_batch_frac``). 0: pooled, the subset is 0.3% of the rows at 3
    trajectories in 1M"""
    model_finetune_lanes: bool = False
    """fine-tune the models of all the run's expert subsets as lanes of one computation
    (``Dynamics.fit_lanes``: the same fits as one by one up to float rounding, tested; far
    faster on a GPU, where one fine-tune leaves it mostly idle)"""
    model_steps_per_epoch: int | None = None
    model_min_steps_per_epoch: int | None = None
    """dynamics fit: with model_steps_per_epoch unset, an epoch is one pass over the data but at
    least this many minibatch steps, so epoch caps mean as much training on 3 expert
    trajectories as on 1M behaviour transitions (paper preset 1000; quick 0)"""
    model_lr: float = 1e-3
    """T_l's Adam step size (MBPO's 1e-3; on the 2-core CPU 3e-3 reaches in 7.5k steps the holdout
    MSE 1e-3 reaches in 30k, benchmarks/RESULTS.md, not yet measured to early stopping)"""
    model_batch: int = 256
    """T_l's minibatch rows per member"""
    model_lr_schedule: Literal["constant", "cosine"] = "constant"
    """T_l's step size over a fit: constant, or a cosine decay to 0 over the fit's epoch cap
    (stalled hopper's fit at 30k steps on the 2-core CPU: benchmarks/RESULTS.md)"""
    bc_steps: int = 20000
    """BC budget (steps at batch 256): chosen by validation NLL with `python -m mboil_jax.bc_budget`
    (hopper, 3 trajectories: still improving at 20k, experiments/results/bc_budget_hopper_3traj.json)"""
    policy_std: float = 0.3
    """the actor's fixed Gaussian std during training; evaluation uses the mean action.
    0.3, not the paper's public 0.6: on tuning seeds 10-12 (hopper, 3 trajectories) 0.3
    scored 0.65 vs 0.30 (experiments/results/tune_alg2_hopper_std_gpu.json)"""
    policy_init: Literal["bc", "scratch"] = "bc"
    """model-based algorithms: start the actor from the BC policy (trained with --bc-steps on
    the same expert data) or from a random initialisation"""
    compare_bc: bool = True
    """also train BC on the same expert data and print its score beside alg2's"""
    data_dir: str | None = None
    progress: bool = True

    def resolved(self) -> "TrainConfig":
        """The config with every preset-controlled ``None`` filled in."""
        preset = PRESETS[self.preset]
        kw = {k: v for k, v in preset.items() if getattr(self, k) is None}
        if self.penalty_coef is None:
            kw["penalty_coef"] = DEFAULT_PENALTY_COEF[(self.penalty, self.penalty_scale)]
        return dataclasses.replace(self, **kw)

    @property
    def default_run_dir(self) -> str:
        return f"runs/{self.env}-{self.algo}-{self.behaviour}-e{self.expert_trajs}"

    @staticmethod
    def identity_defaults() -> dict:
        """Every field's default (``rundir.prepare``: a field missing from an older run's
        stored identity counts as this)."""
        return {f.name: f.default for f in dataclasses.fields(TrainConfig)
                if f.default is not dataclasses.MISSING and f.name not in NOT_IDENTITY}

    def identity(self) -> dict:
        """The fields that define a run's results (not where or how it is displayed)."""
        d = dataclasses.asdict(self.resolved())
        for k in NOT_IDENTITY:
            d.pop(k)
        d["seeds"] = list(d["seeds"])
        return d


COUNT = Range(lo=1, integer=True)
TRAIN_RANGES: dict[str, Range] = {
    "expert_trajs": COUNT, "behaviour_size": Range(lo=1000, integer=True), "seeds": Range(lo=0, integer=True),
    "epochs": COUNT, "horizon": COUNT, "rollouts": COUNT, "episode_steps": COUNT,
    "penalty_coef": Range(lo=0.0), "bc_coef": Range(lo=0.0), "disc_clip": Range(lo=0.0, lo_open=True),
    "chunk_epochs": COUNT, "eval_episodes": COUNT, "final_eval_episodes": COUNT,
    "model_max_epochs": COUNT, "model_finetune_epochs": COUNT, "model_steps_per_epoch": COUNT,
    "model_min_steps_per_epoch": Range(lo=0, integer=True), "bc_steps": COUNT,
    "policy_std": Range(lo=0.0, lo_open=True), "model_logvar_min": Range(hi=0.5, hi_open=True),
    "model_finetune_expert_frac": Range(lo=0.0, hi=1.0, hi_open=True),
    "model_lr": Range(lo=0.0, lo_open=True), "model_batch": COUNT,
}
"""every numeric ``TrainConfig`` field's range (``inputs.validate`` checks them before anything is
written; a new numeric field without an entry fails ``tests/test_bad_inputs.py``)"""
