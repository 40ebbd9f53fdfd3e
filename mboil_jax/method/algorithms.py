"""Algorithm 2 (and its variants) as one pure epoch function.

``epoch(state, data, key) -> (state, metrics)``:
  start states -> rollout of the policy in T_l (N x H) -> k discriminator updates
  (expert vs rollout) -> reward ``score(f(s')) - lambda * U(s, a)`` -> GAE -> PPO passes
  with a BC term on expert (s, a).

Everything below is written for one seed; ``make_chunk_fn`` vmaps it over the seed axis
and scans it over a chunk of epochs inside one ``jit``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from mboil_jax.method.discriminator import DiscConfig, Discriminator
from mboil_jax.method.dynamics import Dynamics, EnsembleModel
from mboil_jax.method.ppo import ActorCritic, Batch, PolicyParams, PPOConfig, gae, ppo_loss

START_STATES = ("behaviour", "expert", "initial", "arbitrary")


@dataclasses.dataclass(frozen=True)
class EpochConfig:
    """What one epoch does (the algorithm's knobs)."""

    horizon: int = 10
    rollouts: int = 5000
    penalty_coef: float = 1.0
    start_states: str = "behaviour"
    disc_input: str = "state"
    """'state' (Algorithm 2) or 'state_action' (Algorithm 1)"""
    use_disc: bool = True
    """False: no discriminator reward (offline_rl uses a reward model instead)"""
    episode_envs: int = 0
    """> 0 (true-env rollouts only): instead of ``rollouts`` segments of ``horizon`` steps from
    start states, ``episode_envs`` copies run ``episode_length`` steps of whole episodes from
    the env's reset distribution (``rollout.true_env_episodes``; start_states unused)"""
    episode_length: int = 0

    def __post_init__(self):
        if self.start_states not in START_STATES:
            raise ValueError(f"unknown start_states {self.start_states!r}: expected one of {START_STATES}")
        if self.horizon < 1 or self.rollouts < 1:
            raise ValueError("horizon and rollouts must be >= 1")
        if self.episode_envs < 0 or (self.episode_envs > 0 and self.episode_length < 1):
            raise ValueError("episode_envs must be >= 0, and episode_length >= 1 where it is > 0")

    @property
    def samples_per_epoch(self) -> int:
        if self.episode_envs:
            return self.episode_envs * self.episode_length
        return self.horizon * self.rollouts


class TrainState(struct.PyTreeNode):
    """Per-seed training state (the driver stacks seeds on a leading axis)."""

    policy: PolicyParams
    policy_opt: Any
    disc: Any
    disc_opt: Any
    epoch: jax.Array


class EpochData(struct.PyTreeNode):
    """Everything an epoch reads. Per-seed fields have a leading seed axis in the driver;
    ``start_shared`` (the behaviour states) is shared by all seeds.

    model: the fitted ensemble. expert_obs/expert_act/expert_next_obs ``[Me, ...]``: the
    seed's expert trajectories. start_seed ``[Q, d]``, start_shared ``[P, d]``: the two
    pools start states are drawn from (union, uniformly over rows). Per-seed arrays are
    zero-padded to a common length; ``expert_count``/``start_seed_count`` give the number
    of real rows (only those are ever sampled). box_lo/box_hi ``[d]``:
    the data's bounding box ('arbitrary' starts).

    Each lane's own start-state mode (the trainer's data; None: ``EpochConfig.start_states``
    for every lane): ``start_box`` (bool) draws uniformly from the box, else from the union of
    ``start_shared[start_shared_lo : start_shared_lo + start_shared_count]`` and the lane's
    own pool ('expert': count 0; 'initial': the block of episode starts).
    """

    model: EnsembleModel
    expert_obs: jax.Array
    expert_act: jax.Array
    expert_next_obs: jax.Array
    expert_count: jax.Array
    start_seed: jax.Array
    start_seed_count: jax.Array
    start_shared: jax.Array
    box_lo: jax.Array
    box_hi: jax.Array
    reward_params: Any = None
    """offline_rl only: the fitted reward model (per seed)"""
    penalty_coef: jax.Array | None = None
    """lambda (per seed, scalar); None: ``EpochConfig.penalty_coef``. Traced, so a sweep
    over lambda is a vmap axis and compiles once."""
    bc_coef: jax.Array | None = None
    """BC weight (per seed, scalar); None: ``PPOConfig.bc_coef``"""
    start_box: jax.Array | None = None
    start_shared_lo: jax.Array | None = None
    start_shared_count: jax.Array | None = None


PER_SEED_AXES = EpochData(model=0, expert_obs=0, expert_act=0, expert_next_obs=0, expert_count=0, start_seed=0,
                          start_seed_count=0, start_shared=None, box_lo=0, box_hi=0, reward_params=0,
                          penalty_coef=0, bc_coef=0, start_box=0, start_shared_lo=0, start_shared_count=0)


def tile_lanes(data: EpochData, times: int, axes: EpochData = PER_SEED_AXES) -> EpochData:
    """``data`` with S lanes as ``times * S`` lanes: lane ``g * S + i`` is lane ``i`` (a grid of
    ``times`` settings over the same seeds). Every per-lane field (axis 0 in ``axes``) is repeated,
    whichever fields the data carries; shared fields (axis None) and absent ones (None) are kept."""
    def tile(axis, x):
        if axis is None or x is None:
            return x
        return jax.tree_util.tree_map(lambda a: jnp.concatenate([a] * times), x)

    return EpochData(**{f.name: tile(getattr(axes, f.name), getattr(data, f.name))
                        for f in dataclasses.fields(EpochData)})


class Algorithm2:
    """Static parts of Algorithm 2: networks, optimisers and configs."""

    def __init__(self, obs_size: int, act_size: int, dynamics: Dynamics, ac: ActorCritic,
                 epoch_cfg: EpochConfig = EpochConfig(), ppo_cfg: PPOConfig = PPOConfig(),
                 disc_cfg: DiscConfig = DiscConfig(), reward_model=None, true_env=None):
        """``true_env``: an ``MjxEnv`` to roll out in instead of T_l (Adversarial IL); start
        pools then hold ``concat(qpos, qvel)`` rows instead of observations."""
        self.reward_model = reward_model
        self.true_env = true_env
        self.obs_size, self.act_size = obs_size, act_size
        self.dyn, self.ac = dynamics, ac
        self.cfg, self.ppo_cfg, self.disc_cfg = epoch_cfg, ppo_cfg, disc_cfg
        disc_in = obs_size + (act_size if epoch_cfg.disc_input == "state_action" else 0)
        self.disc = Discriminator(disc_in, disc_cfg)
        self.policy_opt = optax.chain(optax.clip_by_global_norm(ppo_cfg.max_grad_norm), optax.adam(ppo_cfg.lr))

    # ------------------------------------------------------------------ state
    def init(self, key) -> TrainState:
        kp, kd = jax.random.split(key)
        policy = self.ac.init(kp)
        disc, disc_opt = self.disc.init(kd)
        return TrainState(policy, self.policy_opt.init(policy), disc, disc_opt, jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------ pieces
    def sample_start(self, data: EpochData, key):
        """``[N, d]`` start states of one lane: uniform in the box for 'arbitrary', else uniform
        over the union of the lane's range of ``start_shared`` and its own pool. The lane's mode
        is its own (``EpochData.start_box`` and range) or, where the data gives none,
        ``EpochConfig.start_states`` for every lane (the whole shared pool for 'behaviour' and
        'initial', none of it for 'expert')."""
        n = self.cfg.rollouts
        if data.start_box is None:
            mode = self.cfg.start_states
            lo, p, in_box = 0, data.start_shared.shape[0] if mode in ("behaviour", "initial") else 0, mode == "arbitrary"
        else:
            lo, p, in_box = data.start_shared_lo, data.start_shared_count, data.start_box
        q = data.start_seed_count
        i = jax.random.randint(key, (n,), 0, p + q)
        shared = data.start_shared[lo + jnp.clip(i, 0, jnp.maximum(p - 1, 0))]
        own = data.start_seed[jnp.clip(i - p, 0, q - 1)]
        u = jax.random.uniform(key, data.box_lo.shape[:-1] + (n, data.box_lo.shape[-1]))
        box = data.box_lo + u * (data.box_hi - data.box_lo)
        return jnp.where(in_box, box, jnp.where((i < p)[:, None], shared, own))

    def policy_apply(self, params: PolicyParams, obs, key):
        a, logp = self.ac.sample(params, obs, key)
        return jnp.clip(a, -1.0, 1.0), {"raw_action": a, "logp": logp}

    def disc_features(self, state, obs, act):
        """The discriminator's input rows: ``state [..., d]`` (Algorithm 2: a rollout's next
        state, an expert's state) or ``concat(obs, act) [..., d + a]`` (Algorithm 1)."""
        return state if self.cfg.disc_input == "state" else jnp.concatenate([obs, act], -1)

    def rollout(self, state: TrainState, data: EpochData, key):
        k_start, k_roll = jax.random.split(key)
        if self.true_env is not None and self.cfg.episode_envs:  # whole episodes from reset: no start states
            from mboil_jax.method.rollout import true_env_episodes

            return true_env_episodes(self.true_env, self.policy_apply, state.policy, self.cfg.episode_envs,
                                     self.cfg.episode_length, k_roll)
        start = self.sample_start(data, k_start)
        if self.true_env is not None:
            from mboil_jax.method.rollout import true_env_rollout

            return true_env_rollout(self.true_env, self.policy_apply, state.policy, start, self.cfg.horizon, k_roll)
        return self.dyn.rollout(data.model, self.policy_apply, state.policy, start, self.cfg.horizon, k_roll)

    def discriminator_step(self, state: TrainState, data: EpochData, roll, key):
        expert_x = self.disc_features(data.expert_obs, data.expert_obs, data.expert_act)
        policy_x = self.disc_features(roll.next_obs, roll.obs, roll.actions)
        policy_x = policy_x.reshape(-1, policy_x.shape[-1])
        w = roll.valid.reshape(-1).astype(jnp.float32)
        return self.disc.update(state.disc, state.disc_opt, expert_x, data.expert_count, policy_x, w, key)

    def rewards(self, disc_params, roll, data: EpochData | None = None):
        if not self.cfg.use_disc:
            score = self.reward_model.apply(data.reward_params, roll.obs, roll.actions, roll.next_obs)
        else:
            score = self.disc.reward(disc_params, self.disc_features(roll.next_obs, roll.obs, roll.actions))
        lam = self.cfg.penalty_coef if data is None or data.penalty_coef is None else data.penalty_coef
        return score - lam * roll.uncertainty, score

    def ppo_update(self, state: TrainState, data: EpochData, roll, rewards, key):
        cfg = self.ppo_cfg
        # a rollout's obs[t + 1] is its next_obs[t] (Rollout's invariant), so the critic runs
        # on H + 1 rows of states instead of 2H: values [H, N], next_values [H, N]
        v = self.ac.value(state.policy, jnp.concatenate([roll.obs, roll.next_obs[-1:]], 0))
        values, next_values = v[:-1], v[1:]
        adv, ret = gae(rewards, values, next_values, roll.terminated, roll.truncated, roll.valid,
                       cfg.gamma, cfg.gae_lambda)
        w = roll.valid.astype(jnp.float32)
        if cfg.normalize_advantages:
            m = jnp.sum(adv * w) / jnp.maximum(w.sum(), 1.0)
            s = jnp.sqrt(jnp.sum((adv - m) ** 2 * w) / jnp.maximum(w.sum(), 1.0))
            adv = (adv - m) / (s + 1e-8) * w
        flat = Batch(obs=roll.obs.reshape(-1, self.obs_size), actions=roll.policy_aux["raw_action"].reshape(-1, self.act_size),
                     logp=roll.policy_aux["logp"].reshape(-1), advantages=adv.reshape(-1), returns=ret.reshape(-1),
                     weight=w.reshape(-1))
        n = flat.obs.shape[0]
        mb = n // cfg.minibatches
        bc_coef = cfg.bc_coef if data.bc_coef is None else data.bc_coef
        loss_fn = lambda p, b, eo, ea: ppo_loss(self.ac, cfg, p, b, eo, ea, bc_coef)  # noqa: E731

        def minibatch_step(carry, xs):
            params, opt_state = carry
            idx, k = xs
            b = jax.tree_util.tree_map(lambda x: x[idx], flat)
            e = jax.random.randint(k, (cfg.bc_batch,), 0, data.expert_count)
            (_, m), g = jax.value_and_grad(loss_fn, has_aux=True)(params, b, data.expert_obs[e], data.expert_act[e])
            upd, opt_state = self.policy_opt.update(g, opt_state, params)
            return (optax.apply_updates(params, upd), opt_state), m

        def pass_step(carry, k):
            k_perm, k_mb = jax.random.split(k)
            perm = jax.random.permutation(k_perm, n)[: mb * cfg.minibatches].reshape(cfg.minibatches, mb)
            return jax.lax.scan(minibatch_step, carry, (perm, jax.random.split(k_mb, cfg.minibatches)))

        (policy, policy_opt), metrics = jax.lax.scan(pass_step, (state.policy, state.policy_opt),
                                                     jax.random.split(key, cfg.passes))
        metrics = jax.tree_util.tree_map(lambda x: x[-1, -1], metrics)
        metrics["value_mean"] = jnp.sum(values * w) / jnp.maximum(w.sum(), 1.0)
        return policy, policy_opt, metrics

    # ------------------------------------------------------------------ epoch
    def epoch(self, state: TrainState, data: EpochData, key):
        k_roll, k_disc, k_ppo = jax.random.split(key, 3)
        roll = self.rollout(state, data, k_roll)
        if self.cfg.use_disc:
            disc, disc_opt, dm = self.discriminator_step(state, data, roll, k_disc)
        else:
            disc, disc_opt, dm = state.disc, state.disc_opt, {}
        rewards, score = self.rewards(disc, roll, data)
        policy, policy_opt, pm = self.ppo_update(state, data, roll, rewards, k_ppo)
        w = roll.valid.astype(jnp.float32)
        wsum = jnp.maximum(w.sum(), 1.0)
        metrics = {**dm, **pm, **reward_term_metrics(score, score - rewards, roll.valid),
                   "uncertainty_mean": jnp.sum(roll.uncertainty * w) / wsum,
                   "reward_mean": jnp.sum(rewards * w) / wsum,
                   "terminated_frac": roll.terminated.any(0).mean(),
                   "valid_frac": w.mean()}
        new = TrainState(policy, policy_opt, disc, disc_opt, state.epoch + 1)
        return new, metrics


def reward_term_metrics(score, penalty, valid) -> dict:
    """How the two terms of the PPO reward ``score - penalty`` vary across the epoch's
    model-rollout samples (``[H, N]`` each; ``valid`` masks the steps after a termination).

    Per step: the mean and standard deviation of ``score`` (sigmoid(f) of the next state)
    and of ``penalty`` (lambda * U / U_ref), and their Pearson correlation. Per rollout: the
    standard deviation across the N rollouts of each term's sum over the rollout's valid
    steps, the spread the return (and so PPO's ranking of rollouts) sees. A penalty whose
    spread is far above the score's decides which rollouts PPO favours; a correlation near
    -1 says U and the discriminator rank states alike."""
    w = valid.astype(jnp.float32)
    n = jnp.maximum(w.sum(), 1.0)

    def mean_std(x):
        m = jnp.sum(x * w) / n
        return m, jnp.sqrt(jnp.sum((x - m) ** 2 * w) / n)

    (sm, ss), (pm, ps) = mean_std(score), mean_std(penalty)
    cov = jnp.sum((score - sm) * (penalty - pm) * w) / n
    corr = jnp.where(ss * ps > 0, cov / jnp.maximum(ss * ps, 1e-30), 0.0)
    sums = lambda x: jnp.sum(x * w, 0)  # noqa: E731  [N]
    return {"disc_score_mean": sm, "disc_score_std": ss, "penalty_mean": pm, "penalty_std": ps,
            "score_penalty_corr": corr, "rollout_score_std": jnp.std(sums(score)),
            "rollout_penalty_std": jnp.std(sums(penalty))}


def epoch_keys(seed_keys, start_epoch: int, num_epochs: int):
    """Per-seed, per-epoch keys ``[S, E, 2]`` = fold_in(seed_key, epoch): a chunk's keys
    depend only on the epoch numbers, so resumed runs replay the same randomness."""
    epochs = jnp.arange(start_epoch, start_epoch + num_epochs)
    return jax.vmap(lambda k: jax.vmap(lambda e: jax.random.fold_in(k, e))(epochs))(seed_keys)


def _take_lane(tree, axes):
    """Lane 0 of ``tree`` along ``axes`` (a prefix tree of ints / None, as vmap's in_axes)."""

    def take(ax, sub):
        if ax is None or sub is None:
            return sub
        return jax.tree_util.tree_map(lambda x: jnp.squeeze(x, ax), sub)

    return jax.tree_util.tree_map(take, axes, tree, is_leaf=lambda x: x is None)


def make_chunk_fn(algo, data_axes=PER_SEED_AXES, max_traces: int = 1, plain_single_lane: bool = True):
    """``jit(vmap over seeds)(scan over epochs)``: ``(states [S], data, keys [S, E]) ->
    (states, metrics [S, E])``. Guarded against unnoticed recompiles.

    With one lane (S = 1) the scan runs without the vmap and the seed axis is restored
    on the outputs: the same numbers (tests/test_algorithms.py), and on a GPU the vmapped
    single-seed epoch measured 3x slower than the plain one (52 vs 16.5 ms, H200,
    benchmarks/RESULTS.md). ``plain_single_lane=False`` keeps the vmap at S = 1 (timing)."""

    def one_seed(state, d, ks):
        return jax.lax.scan(lambda s, k: algo.epoch(s, d, k), state, ks)

    @jax.jit
    @chex.assert_max_traces(n=max_traces)
    def run_chunk(states, data, keys):
        if plain_single_lane and keys.shape[0] == 1:
            out = one_seed(_take_lane(states, 0), _take_lane(data, data_axes), keys[0])
            return jax.tree_util.tree_map(lambda x: x[None], out)
        return jax.vmap(one_seed, in_axes=(0, data_axes, 0))(states, data, keys)

    return run_chunk
