"""Learned dynamics T_l: a probabilistic ensemble over state changes, with uncertainty.

* ``Dynamics(obs_size, act_size, config, task)`` owns the (static) network definition.
* ``Dynamics.fit(data, key)`` fits K members by Gaussian NLL on (s, a) -> s' - s with a
  holdout split, early stopping and elite selection; returns an ``EnsembleModel`` pytree.
* ``Dynamics.step(model, s, a, key)`` samples s' and returns U(s, a) (``aleatoric`` or
  ``disagreement``) and the task's termination of s'.
* ``Dynamics.rollout(...)`` scans H steps over N start states: ``[H, N, ...]`` outputs.

Members are one GaussianMLP vmapped over stacked parameters (``jax.vmap`` over the
leading member axis of every leaf), so the K (or E elite) forwards are one batched
computation.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from mboil_jax.method.networks import GaussianMLP


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
    """Ensemble and fitting settings (defaults: MBPO/MOPO and the paper: K=7, 5 elites)."""

    num_members: int = 7
    num_elites: int = 5
    hidden: tuple[int, ...] = (200, 200, 200, 200)
    lr: float = 1e-3
    lr_schedule: str = "constant"
    """'constant' (MBPO's Adam at ``lr``) or 'cosine': the step size decays from ``lr`` to
    ``lr * lr_final_frac`` along a cosine over the fit's step budget (its epoch cap times
    the steps per epoch), after ``lr_warmup_steps`` of linear warm-up"""
    lr_final_frac: float = 0.0
    lr_warmup_steps: int = 0
    batch_size: int = 256
    holdout_ratio: float = 0.1
    max_holdout: int = 5000
    max_epochs: int = 200
    """upper bound on epochs; early stopping usually ends the fit sooner"""
    steps_per_epoch: int | None = None
    """minibatch steps per epoch; None = one pass over the training split (but at least
    ``min_steps_per_epoch``)"""
    min_steps_per_epoch: int = 0
    """with ``steps_per_epoch`` None, the fewest minibatch steps an epoch takes. One pass over
    3 expert trajectories (2,700 training transitions) is 10 steps at batch 256, so an epoch
    cap or the early-stopping patience sized for the 1M-transition behaviour data (3,900
    steps a pass) would end an expert-only fit after a few hundred steps, far from
    converged (experiments/README.md, Table 3)"""
    own_batch_frac: float = 0.0
    """fits told their last ``own_rows`` rows are the run's own (a fine-tune on behaviour +
    expert subset): the share of every minibatch drawn from those rows' training split (with
    replacement), which also get a holdout of their own (``holdout_ratio`` of them), the
    early-stopping loss then the mean of the two holdouts'. 0: pooled, the own rows are rows
    like any other (with 3 trajectories in 1M behaviour transitions, 0.3% of every minibatch
    and about 15 of the 5,000 holdout rows)"""
    patience: int = 5
    """stop after this many epochs in which no member improved its holdout loss by > improvement"""
    improvement: float = 0.01
    weight_decay: tuple[float, ...] = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
    """L2 coefficient per layer (hidden layers then output; MBPO's values)"""
    logvar_bounds: str = "fixed"
    """'fixed': the log-variance bounds stay at their initial 0.5 / -10 (normalised units), as
    in the paper authors' public code, where they are never optimised; 'learned': MBPO's
    trainable bounds with the ``logvar_bound_coef`` term. Learned bounds collapse in long
    fits: Adam moves each bound by about ``lr`` per step against the constant 0.01 pull, so
    over ~10^5 steps they close in on the predicted log-variances until those sit at a bound
    on every input, and the aleatoric U becomes a constant (experiments/results/uncertainty.md)"""
    logvar_max: float = 0.5
    logvar_min: float = -20.0
    """the bounds' initial values (normalised units; with 'fixed', their values). The lower
    one is -20, not MBPO's -10: fits to early stopping predict log-variances below -10 on most
    hopper inputs (experiments/results/logvar_floor.md)"""
    logvar_bound_coef: float = 0.01
    """weight of MBPO's ``sum(max_logvar) - sum(min_logvar)`` term (``logvar_bounds='learned'``)"""
    step_mode: str = "sample"
    """next state: 'sample' (random elite, Gaussian sample), 'elite_mean' (random elite's
    mean), 'ensemble_mean' (mean over elites)"""
    penalty: str = "aleatoric"
    """U(s, a), a key of ``UNCERTAINTY``"""
    terminate: bool = True
    """apply the task's termination rule to predicted states"""

    def __post_init__(self):
        if self.num_elites > self.num_members or self.num_elites < 1:
            raise ValueError(f"num_elites must be in [1, num_members], got {self.num_elites}/{self.num_members}")
        if self.step_mode not in ("sample", "elite_mean", "ensemble_mean"):
            raise ValueError(f"unknown step_mode {self.step_mode!r}")
        if self.penalty not in UNCERTAINTY:
            raise ValueError(f"unknown penalty {self.penalty!r}: expected one of {sorted(UNCERTAINTY)}")
        if not self.logvar_min < self.logvar_max:
            raise ValueError(f"logvar_min must be below logvar_max, got {self.logvar_min} / {self.logvar_max}")
        if self.logvar_bounds not in ("fixed", "learned"):
            raise ValueError(f"unknown logvar_bounds {self.logvar_bounds!r}: expected 'fixed' or 'learned'")
        if not 0.0 <= self.own_batch_frac < 1.0:
            raise ValueError(f"own_batch_frac must be in [0, 1), got {self.own_batch_frac}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"unknown lr_schedule {self.lr_schedule!r}: expected 'constant' or 'cosine'")
        if not 0.0 <= self.lr_final_frac <= 1.0 or self.lr_warmup_steps < 0:
            raise ValueError(f"lr_final_frac must be in [0, 1] and lr_warmup_steps >= 0, got "
                             f"{self.lr_final_frac} / {self.lr_warmup_steps}")
        if len(self.weight_decay) != len(self.hidden) + 1:
            raise ValueError("weight_decay needs one value per hidden layer plus the output layer")


class Normaliser(struct.PyTreeNode):
    """Input (s, a) and output (s' - s) statistics of the training split."""

    in_mean: jax.Array
    in_std: jax.Array
    out_mean: jax.Array
    out_std: jax.Array


class EnsembleModel(struct.PyTreeNode):
    """A fitted ensemble: stacked params ``[K, ...]``, normaliser, elite indices ``[E]``."""

    params: Any
    norm: Normaliser
    elites: jax.Array
    holdout_mse: jax.Array


class Transitions(NamedTuple):
    """``obs [N, d]``, ``actions [N, a]``, ``next_obs [N, d]``."""

    obs: Any
    actions: Any
    next_obs: Any


class Prediction(NamedTuple):
    """Elite predictions in state units: ``mean``, ``std`` ``[E, N, d]`` of s' - s;
    ``scale`` ``[d]`` the fit's per-dimension std of s' - s (its output normaliser)."""

    mean: jax.Array
    std: jax.Array
    scale: jax.Array


def _spread(pred: Prediction):
    return pred.mean - pred.mean.mean(0, keepdims=True)


# U(s, a) [N] from elite predictions: each estimator is max over elites of a vector norm.
# '_norm' variants measure each output dimension in units of its std over the fit's data,
# so the high-variance velocity dimensions do not decide U alone.
UNCERTAINTY: dict[str, Callable[[Prediction], jax.Array]] = {
    "aleatoric": lambda p: jnp.max(jnp.linalg.norm(p.std, axis=-1), axis=0),
    "aleatoric_norm": lambda p: jnp.max(jnp.linalg.norm(p.std / p.scale, axis=-1), axis=0),
    "disagreement": lambda p: jnp.max(jnp.linalg.norm(_spread(p), axis=-1), axis=0),
    "disagreement_norm": lambda p: jnp.max(jnp.linalg.norm(_spread(p) / p.scale, axis=-1), axis=0),
}
"""'aleatoric' = max_i ||sigma_i||_2 (the paper's, after MOPO); 'disagreement' = max_i
||mu_i - mean_j mu_j||_2 over the elites (the paper authors' public code, over all members)"""


class StepOutput(NamedTuple):
    next_obs: jax.Array  # [N, d]
    uncertainty: jax.Array  # [N]
    terminated: jax.Array  # [N] bool


class Rollout(NamedTuple):
    """A model rollout; every field ``[H, N, ...]``.

    ``obs[t + 1]`` equals ``next_obs[t]`` (the trainer evaluates the critic once per
    state on that basis). ``valid`` is False at steps after a termination (their values
    are meaningless).
    ``truncated`` is True at the last step for rollouts that did not terminate: a
    rollout that reaches H is truncated, not terminated.
    """

    obs: jax.Array
    actions: jax.Array
    next_obs: jax.Array
    uncertainty: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    valid: jax.Array
    policy_aux: Any


class FitState(struct.PyTreeNode):
    params: Any
    opt_state: Any


class FitCarry(struct.PyTreeNode):
    """Everything ``Dynamics.fit`` carries from one epoch to the next: a fit restarted from
    it (with the epochs' history) continues exactly as the uninterrupted fit would."""

    state: FitState
    best_params: Any
    best_mse: jax.Array
    """[K] best holdout MSE per member so far"""
    since: jax.Array
    """epochs since any member last improved by more than ``improvement``"""
    next_epoch: jax.Array
    key: jax.Array


class FitSnapshots:
    """Where ``Dynamics.fit`` keeps its progress (interface; ``run.model_cache.PartialFit``
    keeps it on disk). ``restore(like)``: ``(FitCarry, history)`` saved before, or None;
    ``save(carry, history)``: called after every epoch (it decides whether to write)."""

    def restore(self, like: FitCarry):
        return None

    def save(self, carry: FitCarry, history: list[dict]) -> None:
        pass


def gaussian_nll(mean, logvar, target):
    """Gaussian negative log-likelihood per dimension, averaged over all leading axes:
    ``mean(0.5 * ((y - mu)^2 exp(-logvar) + logvar + log(2 pi)))``."""
    return 0.5 * jnp.mean((target - mean) ** 2 * jnp.exp(-logvar) + logvar + math.log(2 * math.pi))


def own_draws(key, members: int, n_own: int, count: int):
    """Member k's ``count`` own-row indices of one epoch ``[K, count]`` (with replacement;
    from ``fold_in(key, 1)``, so the other rows' draws from ``key`` stay as without them)."""
    ks = jax.random.split(jax.random.fold_in(key, 1), members)
    return jax.vmap(lambda k: jax.random.randint(k, (count,), 0, n_own))(ks)


class Dynamics:
    """Static definition of the ensemble for one (obs_size, act_size) and task."""

    def __init__(self, obs_size: int, act_size: int, config: DynamicsConfig = DynamicsConfig(), task=None):
        self.obs_size, self.act_size = obs_size, act_size
        self.config = config
        self.task = task
        self.member = GaussianMLP(out_size=obs_size, hidden=tuple(config.hidden), logvar_max=config.logvar_max,
                                  logvar_min=config.logvar_min)

    # ----------------------------------------------------------------- network
    def init_params(self, key):
        keys = jax.random.split(key, self.config.num_members)
        x = jnp.zeros((1, self.obs_size + self.act_size))
        return jax.vmap(lambda k: self.member.init(k, x))(keys)

    def apply_members(self, params, x):
        """``params`` stacked ``[M, ...]``; ``x`` ``[M, B, in]`` or shared ``[B, in]``."""
        in_axes = (0, 0) if x.ndim == 3 else (0, None)
        return jax.vmap(self.member.apply, in_axes=in_axes)(params, x)

    # ----------------------------------------------------------------- losses
    def loss(self, params, x, y):
        """Training loss on per-member batches ``x [K, B, in]``, ``y [K, B, out]`` (normalised)."""
        cfg = self.config
        p = params["params"]
        if cfg.logvar_bounds == "fixed":  # constants: zero gradient, so Adam never moves them
            frozen = {k: jax.lax.stop_gradient(p[k]) for k in ("max_logvar", "min_logvar")}
            params = dict(params, params=dict(p, **frozen))
        mean, logvar = self.apply_members(params, x)
        nll = jax.vmap(gaussian_nll)(mean, logvar, y)  # [K]
        bounds = 0.0
        if cfg.logvar_bounds == "learned":
            bounds = cfg.logvar_bound_coef * (jnp.sum(p["max_logvar"]) - jnp.sum(p["min_logvar"]))
        layers = [f"hidden_{i}" for i in range(len(cfg.hidden))] + ["out"]
        l2 = sum(wd * 0.5 * jnp.sum(p[name]["kernel"] ** 2) for wd, name in zip(cfg.weight_decay, layers))
        return jnp.sum(nll) + bounds + l2, nll

    def _optimizer(self):
        return optax.adam(self.config.lr)

    def lr_factor(self, t, total):
        """The step size of update ``t`` (0-based) of ``total`` as a fraction of ``lr``
        (``lr_schedule``); traced ``t`` and ``total`` are fine."""
        cfg = self.config
        frac = jnp.clip(t / jnp.maximum(total, 1), 0.0, 1.0)
        f = cfg.lr_final_frac + (1.0 - cfg.lr_final_frac) * 0.5 * (1.0 + jnp.cos(jnp.pi * frac))
        if cfg.lr_warmup_steps:
            f = f * jnp.minimum(1.0, (t + 1.0) / cfg.lr_warmup_steps)
        return f

    def scheduled(self, upd, t, total):
        """Adam's update ``upd`` scaled by ``lr_factor(t, total)`` (unchanged when constant)."""
        if self.config.lr_schedule == "constant":
            return upd
        f = self.lr_factor(t, total)
        return jax.tree_util.tree_map(lambda u: u * f, upd)

    def _train_epoch(self, state: FitState, x, y, key, steps: int, batch: int | None = None, x_own=None, y_own=None,
                     own_batch: int = 0, t0=0, total=1):
        """``steps`` minibatch updates; member k reads its own permutation of the data. With
        ``own_batch`` > 0 each minibatch is ``batch - own_batch`` rows of ``x, y`` and
        ``own_batch`` rows of ``x_own, y_own`` drawn with replacement. ``t0``: the fit's
        updates before this epoch, of ``total`` (the step-size schedule's position)."""
        cfg = self.config
        batch = (batch or cfg.batch_size) - own_batch
        n = x.shape[0]
        keys = jax.random.split(key, cfg.num_members)
        own_idx = own_draws(key, cfg.num_members, x_own.shape[0], steps * own_batch) if own_batch else None
        if steps * batch < n // 2:
            # a partial epoch: sample rows (with replacement, a bootstrap per member) instead
            # of sorting K permutations of all N rows
            perms = jax.vmap(lambda k: jax.random.randint(k, (steps * batch,), 0, n))(keys)  # [K, S*B]
            n = steps * batch
        else:
            perms = jax.vmap(lambda k: jax.random.permutation(k, n))(keys)  # [K, N]
        opt = self._optimizer()

        def body(st, i):
            idx = jax.lax.dynamic_slice_in_dim(perms, (i * batch) % (n - batch + 1), batch, axis=1)
            xb, yb = x[idx], y[idx]
            if own_batch:
                jdx = jax.lax.dynamic_slice_in_dim(own_idx, i * own_batch, own_batch, axis=1)
                xb, yb = jnp.concatenate([xb, x_own[jdx]], 1), jnp.concatenate([yb, y_own[jdx]], 1)
            (loss, nll), grads = jax.value_and_grad(self.loss, has_aux=True)(st.params, xb, yb)
            upd, opt_state = opt.update(grads, st.opt_state, st.params)
            upd = self.scheduled(upd, t0 + i, total)
            return FitState(optax.apply_updates(st.params, upd), opt_state), nll

        state, nll = jax.lax.scan(body, state, jnp.arange(steps))
        return state, nll.mean(0)

    def _holdout_metrics(self, params, x, y, mask=None):
        """Holdout MSE and NLL per member on normalised targets ``[K]``; with ``mask [N]``
        only the rows where it is 1 count (zero-padded lanes)."""
        mean, logvar = self.apply_members(params, x)
        if mask is None:
            mse = jnp.mean((mean - y[None]) ** 2, axis=(1, 2))
            nll = jax.vmap(gaussian_nll, in_axes=(0, 0, None))(mean, logvar, y)
            return mse, nll
        w = mask / mask.sum()
        mse = jnp.sum(jnp.mean((mean - y[None]) ** 2, axis=-1) * w, axis=-1)
        nll = jnp.sum(jnp.mean(0.5 * ((y[None] - mean) ** 2 * jnp.exp(-logvar) + logvar + math.log(2 * math.pi)),
                               axis=-1) * w, axis=-1)
        return mse, nll

    @staticmethod
    def mean_of_holdouts(pooled, own):
        """A stratified fit's early-stopping metrics: the mean of the pooled and the own
        holdout's ``(mse, nll)``, each ``[K]``."""
        (m1, n1), (m2, n2) = pooled, own
        return 0.5 * (m1 + m2), 0.5 * (n1 + n2)

    # ----------------------------------------------------------------- fitting
    def _split(self, data: Transitions, key, own_rows: int = 0):
        """The fit's arrays and holdout split, drawn as ``fit`` draws them: ``x_all [N, in]``,
        ``y_all [N, out]`` (s' - s), holdout and training row indices, the keys left (epoch
        key, init key) and the own rows' holdout and training indices (empty unless
        stratified: ``own_rows`` > 0 and ``own_batch_frac`` > 0; the other indices then
        cover the rows before them only)."""
        cfg = self.config
        obs = np.asarray(data.obs, np.float32)
        x_all = np.concatenate([obs, np.asarray(data.actions, np.float32)], -1)
        y_all = np.asarray(data.next_obs, np.float32) - obs
        n = len(x_all)
        if n < 20:
            raise ValueError(f"need at least 20 transitions to fit the dynamics, got {n}")
        key, k_split, k_init = jax.random.split(key, 3)
        none = np.zeros(0, np.int64)
        if not (own_rows and cfg.own_batch_frac):
            perm = np.asarray(jax.random.permutation(k_split, n))
            n_hold = int(min(cfg.max_holdout, max(1, round(cfg.holdout_ratio * n))))
            return x_all, y_all, perm[:n_hold], perm[n_hold:], key, k_init, none, none
        if own_rows < 2 or n - own_rows < 2:
            raise ValueError(f"a stratified fit needs at least 2 own and 2 other rows, got {own_rows} of {n}")
        n_sh = n - own_rows
        perm = np.asarray(jax.random.permutation(k_split, n_sh))
        perm_own = n_sh + np.asarray(jax.random.permutation(jax.random.fold_in(k_split, 1), own_rows))
        n_hold = int(min(cfg.max_holdout, max(1, round(cfg.holdout_ratio * n_sh))))
        n_hold_own = int(min(own_rows - 1, max(1, round(cfg.holdout_ratio * own_rows))))
        return x_all, y_all, perm[:n_hold], perm[n_hold:], key, k_init, perm_own[:n_hold_own], perm_own[n_hold_own:]

    def own_batch(self, batch: int, own_rows: int) -> int:
        """Rows of each minibatch drawn from the own rows (0 unless stratified)."""
        return min(batch - 1, max(1, round(self.config.own_batch_frac * batch))) if own_rows and \
            self.config.own_batch_frac else 0

    def fit(self, data: Transitions, key, progress: bool = True, log: Callable[[dict], None] | None = None,
            init: EnsembleModel | None = None, max_epochs: int | None = None, own_rows: int = 0,
            target_mse: float | None = None, snapshots: FitSnapshots | None = None):
        """Fits the ensemble; returns ``(EnsembleModel, info)``.

        ``init``: start from this fitted model (its parameters and normaliser) instead of
        a fresh initialisation: fine-tuning a shared fit on a superset of its data.
        ``max_epochs`` overrides the config's. ``own_rows``: the last rows of ``data`` are
        the run's own (the expert subset of a fine-tune); with ``own_batch_frac`` > 0 they
        get their share of every minibatch and their own holdout. ``target_mse``: stop once
        the elites' mean best holdout MSE (normalised units) is at or below it (stop reason
        ``target``). ``snapshots``: the fit resumes from the progress they hold and hands them
        its progress after every epoch (a fit cut off and resumed equals the uninterrupted one).
        ``info`` holds per-epoch holdout MSE/NLL, the epochs run and the stop reason.
        """
        from tqdm import tqdm

        cfg = self.config
        x_all, y_all, hold, train, key, k_init, hold_own, train_own = self._split(data, key, own_rows)
        if init is None:
            in_mean, in_std = x_all[train].mean(0), x_all[train].std(0) + 1e-6
            out_mean, out_std = y_all[train].mean(0), y_all[train].std(0) + 1e-6
            norm = Normaliser(*(jnp.asarray(v) for v in (in_mean, in_std, out_mean, out_std)))
        else:  # the parameters were fitted in the initial model's normalised units
            norm = init.norm
            in_mean, in_std, out_mean, out_std = (np.asarray(v) for v in (norm.in_mean, norm.in_std, norm.out_mean,
                                                                          norm.out_std))
        xn = jnp.asarray((x_all - in_mean) / in_std)
        yn = jnp.asarray((y_all - out_mean) / out_std)
        x_tr, y_tr, x_ho, y_ho = xn[train], yn[train], xn[hold], yn[hold]
        x_own, y_own, x_ho_own, y_ho_own = xn[train_own], yn[train_own], xn[hold_own], yn[hold_own]

        params = self.init_params(k_init) if init is None else init.params
        state = FitState(params, self._optimizer().init(params))
        batch = min(cfg.batch_size, len(train) + len(train_own))
        own_b = self.own_batch(batch, len(train_own))
        steps = cfg.steps_per_epoch or max(1, len(train) // (batch - own_b), cfg.min_steps_per_epoch)
        epoch_fn = jax.jit(self._train_epoch, static_argnames=("steps", "batch", "own_batch"))
        base_holdout = jax.jit(self._holdout_metrics)

        def holdout_fn(p, x, y):  # stratified: the mean of the two holdouts' losses
            if not own_b:
                return base_holdout(p, x, y)
            return self.mean_of_holdouts(base_holdout(p, x, y), base_holdout(p, x_ho_own, y_ho_own))

        best_mse, _ = holdout_fn(params, x_ho, y_ho)
        best_mse = np.asarray(best_mse)
        best_params = params
        history, since, stop, start = [], 0, "max_epochs", 0
        if snapshots is not None:
            like = FitCarry(state, best_params, jnp.asarray(best_mse), jnp.asarray(0), jnp.asarray(0), key)
            saved = snapshots.restore(like)
            if saved is not None:
                carry, history = saved
                state, best_params, key = carry.state, carry.best_params, carry.key
                best_mse, since, start = np.asarray(carry.best_mse), int(carry.since), int(carry.next_epoch)
        n_epochs = cfg.max_epochs if max_epochs is None else max_epochs
        if history and target_mse is not None and history[-1]["holdout_mse_elites"] <= target_mse:
            stop, start = "target", n_epochs  # saved after its last epoch, cut off before it returned
        elif history and since > cfg.patience:
            stop, start = "early_stopping", n_epochs
        bar = tqdm(range(start, n_epochs), desc="dynamics fit", disable=not progress, mininterval=2,
                   initial=start, total=n_epochs)
        for epoch in bar:
            key, sub = jax.random.split(key)
            state, train_nll = epoch_fn(state, x_tr, y_tr, sub, steps=steps, batch=batch,
                                        **(dict(x_own=x_own, y_own=y_own, own_batch=own_b) if own_b else {}),
                                        **(dict(t0=epoch * steps, total=n_epochs * steps)
                                           if cfg.lr_schedule != "constant" else {}))
            mse, nll = (np.asarray(v) for v in holdout_fn(state.params, x_ho, y_ho))
            if not np.all(np.isfinite(mse)):
                raise FloatingPointError(f"dynamics fit: non-finite holdout loss at epoch {epoch}: {mse}")
            improved = (best_mse - mse) / np.maximum(best_mse, 1e-12) > cfg.improvement
            better = mse < best_mse
            best_params = jax.tree_util.tree_map(
                lambda b, p: jnp.where(better.reshape((-1,) + (1,) * (p.ndim - 1)), p, b), best_params, state.params
            )
            best_mse = np.where(better, mse, best_mse)
            since = 0 if improved.any() else since + 1
            elite_mse = float(np.sort(best_mse)[: cfg.num_elites].mean())
            rec = {"epoch": epoch, "holdout_mse": float(mse.mean()), "holdout_nll": float(nll.mean()),
                   "train_nll": float(np.asarray(train_nll).mean()), "grad_steps": (epoch + 1) * steps,
                   "holdout_mse_elites": elite_mse}
            history.append(rec)
            if log:
                log(rec)
            bar.set_postfix(holdout_mse=f"{mse.mean():.4f}", nll=f"{nll.mean():.3f}")
            if snapshots is not None:
                snapshots.save(FitCarry(state, best_params, jnp.asarray(best_mse), jnp.asarray(since),
                                        jnp.asarray(epoch + 1), key), history)
            if target_mse is not None and elite_mse <= target_mse:
                stop = "target"
                break
            if since > cfg.patience:
                stop = "early_stopping"
                break
        bar.close()
        elites = np.argsort(best_mse)[: cfg.num_elites]
        model = EnsembleModel(params=best_params, norm=norm, elites=jnp.asarray(elites, jnp.int32),
                              holdout_mse=jnp.asarray(best_mse))
        info = {"history": history, "epochs": len(history), "stop": stop, "n_train": int(len(train) + len(train_own)),
                "n_holdout": int(len(hold) + len(hold_own)), "holdout_mse_elites": float(best_mse[elites].mean()),
                "grad_steps": len(history) * steps}
        if own_b:
            info.update(own_batch=own_b, n_holdout_own=int(len(hold_own)))
        return model, info

    def fit_lanes(self, shared: Transitions, owns: list[Transitions], keys, init: EnsembleModel,
                  max_epochs: int | None = None, progress: bool = True, snapshots: FitSnapshots | None = None):
        """Fine-tunes ``init`` on ``shared + owns[l]`` for every lane l as one computation
        (the lanes a vmap axis): lane l computes what ``fit(concat(shared, owns[l]), keys[l],
        init=init, max_epochs=...)`` computes (the same holdout split, minibatches and early
        stopping), up to float rounding of the batched matmuls. Every lane keeps ``init``'s
        normaliser. ``snapshots``: as ``fit``'s (the carry's leaves gain a leading lane axis,
        its history is one list per lane). Returns ``[(EnsembleModel, info)]``, one per lane."""
        from tqdm import tqdm

        cfg = self.config
        norm = init.norm
        in_mean, in_std, out_mean, out_std = (np.asarray(v) for v in (norm.in_mean, norm.in_std, norm.out_mean,
                                                                      norm.out_std))
        lanes = []
        for own, key in zip(owns, keys):
            both = Transitions(*(np.concatenate([np.asarray(a, np.float32), np.asarray(b, np.float32)])
                                 for a, b in zip(shared, own)))
            x_all, y_all, hold, train, key, _, hold_own, train_own = self._split(both, key, len(own[0]))
            xn, yn = (x_all - in_mean) / in_std, (y_all - out_mean) / out_std
            batch = min(cfg.batch_size, len(train) + len(train_own))
            own_b = self.own_batch(batch, len(train_own))
            lanes.append({"key": key, "x_tr": xn[train], "y_tr": yn[train], "x_ho": xn[hold], "y_ho": yn[hold],
                          "x_own": xn[train_own], "y_own": yn[train_own], "x_ho_own": xn[hold_own],
                          "y_ho_own": yn[hold_own], "batch": (batch, own_b),
                          "steps": cfg.steps_per_epoch or max(1, len(train) // (batch - own_b), cfg.min_steps_per_epoch)})
        batches = {ln["batch"] for ln in lanes}
        if len(batches) != 1:
            raise ValueError(f"fit_lanes: the lanes' minibatch sizes differ ({sorted(batches)}): fit them one by one")
        (batch, own_b), L = batches.pop(), len(lanes)
        sh_b = batch - own_b  # rows of each minibatch from the shared + own pool (all of it unless stratified)
        steps = max(ln["steps"] for ln in lanes)

        def pad(name):
            rows = max(len(ln[name]) for ln in lanes)
            return jnp.asarray(np.stack([np.concatenate([ln[name], np.zeros((rows - len(ln[name]),) + ln[name].shape[1:],
                                                                               np.float32)]) for ln in lanes]))

        x_tr, y_tr, x_ho, y_ho = pad("x_tr"), pad("y_tr"), pad("x_ho"), pad("y_ho")
        ho_mask = jnp.asarray(np.stack([np.arange(x_ho.shape[1]) < len(ln["x_ho"]) for ln in lanes]), jnp.float32)
        n_tr = [len(ln["x_tr"]) for ln in lanes]
        n_own = [len(ln["x_own"]) for ln in lanes]
        if own_b:
            x_own, y_own, x_ho_own, y_ho_own = pad("x_own"), pad("y_own"), pad("x_ho_own"), pad("y_ho_own")
            ho_mask_own = jnp.asarray(np.stack([np.arange(x_ho_own.shape[1]) < len(ln["x_ho_own"]) for ln in lanes]),
                                      jnp.float32)
        else:  # placeholders the vmapped functions ignore
            x_own = y_own = x_ho_own = y_ho_own = ho_mask_own = jnp.zeros((L, 1, 1))
        stack = lambda t: jax.tree_util.tree_map(lambda x: jnp.stack([x] * L), t)  # noqa: E731
        opt = self._optimizer()
        state = FitState(stack(init.params), stack(opt.init(init.params)))

        n_epochs = cfg.max_epochs if max_epochs is None else max_epochs

        def lane_epoch(st, x, y, perms, n, steps_l, xo, yo, own_idx, t0, total):
            def body(st, i):
                idx = jax.lax.dynamic_slice_in_dim(perms, (i * sh_b) % (n - sh_b + 1), sh_b, axis=1)
                xb, yb = x[idx], y[idx]
                if own_b:
                    jdx = jax.lax.dynamic_slice_in_dim(own_idx, i * own_b, own_b, axis=1)
                    xb, yb = jnp.concatenate([xb, xo[jdx]], 1), jnp.concatenate([yb, yo[jdx]], 1)
                (_, nll), grads = jax.value_and_grad(self.loss, has_aux=True)(st.params, xb, yb)
                upd, opt_state = opt.update(grads, st.opt_state, st.params)
                upd = self.scheduled(upd, t0 + i, total)
                new = FitState(optax.apply_updates(st.params, upd), opt_state)
                st = jax.tree_util.tree_map(lambda a, b: jnp.where(i < steps_l, a, b), new, st)
                return st, nll

            st, nll = jax.lax.scan(body, st, jnp.arange(steps))
            return st, nll.mean(0)

        def lane_holdout(params, x, y, mask, xo, yo, mask_own):
            if not own_b:
                return self._holdout_metrics(params, x, y, mask)
            return self.mean_of_holdouts(self._holdout_metrics(params, x, y, mask),
                                         self._holdout_metrics(params, xo, yo, mask_own))

        @functools.partial(jax.jit, static_argnums=(1, 2))
        def draw(key, n, partial):
            """Member k's minibatch order, as ``_train_epoch`` draws it: ``partial`` rows sampled
            with replacement (a partial epoch), or a permutation of all ``n``."""
            ks = jax.random.split(key, cfg.num_members)
            if partial:
                return jax.vmap(lambda k: jax.random.randint(k, (partial,), 0, n))(ks)
            return jax.vmap(lambda k: jax.random.permutation(k, n))(ks)

        epoch_fn = jax.jit(jax.vmap(lane_epoch))
        holdout_fn = jax.jit(jax.vmap(lane_holdout))
        ho_args = (x_ho, y_ho, ho_mask, x_ho_own, y_ho_own, ho_mask_own)
        own_draw = jax.jit(own_draws, static_argnums=(1, 2, 3))
        best_mse = np.asarray(holdout_fn(state.params, *ho_args)[0])  # [L, K]
        best_params = state.params
        keys = [ln["key"] for ln in lanes]
        history, since = [[] for _ in range(L)], np.zeros(L, int)
        stop, done = ["max_epochs"] * L, np.zeros(L, bool)
        start = 0
        if snapshots is not None:
            like = FitCarry(state, best_params, jnp.asarray(best_mse), jnp.asarray(since), jnp.asarray(0),
                            jnp.stack(keys))
            saved = snapshots.restore(like)
            if saved is not None:
                carry, history = saved
                state, best_params, best_mse = carry.state, carry.best_params, np.asarray(carry.best_mse)
                since, start, keys = np.asarray(carry.since).astype(int), int(carry.next_epoch), list(carry.key)
                done = since > cfg.patience  # a lane ends only by early stopping (or at max_epochs)
                stop = ["early_stopping" if d else "max_epochs" for d in done]
        lane_steps = jnp.asarray([ln["steps"] for ln in lanes], jnp.int32)
        epochs = range(start if not done.all() else n_epochs, n_epochs)
        for epoch in tqdm(epochs, desc=f"dynamics fit ({L} lanes)", disable=not progress, mininterval=2):
            perms, n_eff, own_idx = [], [], []
            for i in range(L):  # each lane draws exactly what fit() draws for its data
                keys[i], sub = jax.random.split(keys[i])
                partial = lanes[i]["steps"] * sh_b if lanes[i]["steps"] * sh_b < n_tr[i] // 2 else 0
                perms.append(draw(sub, n_tr[i], partial))
                n_eff.append(partial or n_tr[i])
                own_idx.append(own_draw(sub, cfg.num_members, n_own[i], lanes[i]["steps"] * own_b) if own_b else None)
            width = max(p.shape[1] for p in perms)
            perms = jnp.stack([jnp.pad(p, ((0, 0), (0, width - p.shape[1]))) for p in perms])
            if own_b:
                width = steps * own_b
                own_idx = jnp.stack([jnp.pad(p, ((0, 0), (0, width - p.shape[1]))) for p in own_idx])
            else:
                own_idx = jnp.zeros((L, 1, 1), jnp.int32)
            steps_l = jnp.asarray([0 if done[i] else lanes[i]["steps"] for i in range(L)], jnp.int32)
            state, train_nll = epoch_fn(state, x_tr, y_tr, perms, jnp.asarray(n_eff, jnp.int32), steps_l, x_own, y_own,
                                        own_idx, epoch * lane_steps, n_epochs * lane_steps)
            mse, nll = (np.asarray(v) for v in holdout_fn(state.params, *ho_args))
            if not np.all(np.isfinite(mse[~done])):
                raise FloatingPointError(f"dynamics fit: non-finite holdout loss at epoch {epoch}: {mse}")
            better = (mse < best_mse) & ~done[:, None]
            improved = ((best_mse - mse) / np.maximum(best_mse, 1e-12) > cfg.improvement) & ~done[:, None]
            best_params = jax.tree_util.tree_map(
                lambda b, p: jnp.where(jnp.asarray(better).reshape(better.shape + (1,) * (p.ndim - 2)), p, b),
                best_params, state.params)
            best_mse = np.where(better, mse, best_mse)
            for i in np.flatnonzero(~done):
                since[i] = 0 if improved[i].any() else since[i] + 1
                history[i].append({"epoch": epoch, "holdout_mse": float(mse[i].mean()),
                                   "holdout_nll": float(nll[i].mean()),
                                   "train_nll": float(np.asarray(train_nll[i]).mean()),
                                   "grad_steps": (epoch + 1) * lanes[i]["steps"]})
                if since[i] > cfg.patience:
                    stop[i], done[i] = "early_stopping", True
            if snapshots is not None:
                snapshots.save(FitCarry(state, best_params, jnp.asarray(best_mse), jnp.asarray(since),
                                        jnp.asarray(epoch + 1), jnp.stack(keys)), history)
            if done.all():
                break
        out = []
        for i, ln in enumerate(lanes):
            elites = np.argsort(best_mse[i])[: cfg.num_elites]
            model = EnsembleModel(params=jax.tree_util.tree_map(lambda x: x[i], best_params), norm=norm,
                                  elites=jnp.asarray(elites, jnp.int32), holdout_mse=jnp.asarray(best_mse[i]))
            info = {"history": history[i], "epochs": len(history[i]), "stop": stop[i],
                    "n_train": n_tr[i] + n_own[i], "n_holdout": int(len(ln["x_ho"]) + len(ln["x_ho_own"])),
                    "holdout_mse_elites": float(best_mse[i][elites].mean()),
                    "grad_steps": len(history[i]) * ln["steps"], "lanes": L}
            if own_b:
                info.update(own_batch=own_b, n_holdout_own=int(len(ln["x_ho_own"])))
            out.append((model, info))
        return out

    # ----------------------------------------------------------------- prediction
    def predict(self, model: EnsembleModel, obs, act, elites_only: bool = True) -> Prediction:
        """Per-member Gaussian over s' - s in state units: ``[E, N, d]`` (or ``[K, N, d]``)."""
        norm = model.norm
        params = jax.tree_util.tree_map(lambda p: p[model.elites], model.params) if elites_only else model.params
        x = (jnp.concatenate([obs, act], -1) - norm.in_mean) / norm.in_std
        mean, logvar = self.apply_members(params, x)
        return Prediction(mean=mean * norm.out_std + norm.out_mean, std=jnp.exp(0.5 * logvar) * norm.out_std,
                          scale=norm.out_std)

    @staticmethod
    def uncertainty(pred: Prediction, kind: str):
        """U(s, a) ``[N]`` from elite predictions: ``UNCERTAINTY[kind]``."""
        if kind not in UNCERTAINTY:
            raise ValueError(f"unknown uncertainty {kind!r}: expected one of {sorted(UNCERTAINTY)}")
        return UNCERTAINTY[kind](pred)

    def reference_uncertainty(self, model: EnsembleModel, obs, act, n: int = 10_000, seed: int = 0) -> dict:
        """U(s, a) (``config.penalty``, state units) over ``n`` rows of ``obs [N, d]``, ``act
        [N, a]`` drawn without replacement with ``seed`` (all rows if N <= n): the model's
        uncertainty on the data it was fitted on. ``{"mean", "p10", "p50", "p90"}``; the
        trainer divides the penalty by the mean, U_ref (``--penalty-scale data``), and warns
        when p90 / p10 shows U is nearly constant."""
        idx = np.sort(np.random.default_rng(seed).choice(len(obs), min(n, len(obs)), replace=False))
        if not hasattr(self, "_uncertainty_fn"):  # one compile per instance, not one per model
            self._uncertainty_fn = jax.jit(lambda m, o, a: self.uncertainty(self.predict(m, o, a), self.config.penalty))
        u = np.asarray(self._uncertainty_fn(model, jnp.asarray(obs[idx]), jnp.asarray(act[idx])), np.float64)
        ref = float(u.mean())
        if not np.isfinite(ref) or ref <= 0:
            raise FloatingPointError(f"reference uncertainty U_ref = {ref} (expected a positive number): the "
                                     "model's uncertainty on its own training data is degenerate")
        p10, p50, p90 = (float(v) for v in np.percentile(u, [10, 50, 90]))
        return {"mean": ref, "p10": p10, "p50": p50, "p90": p90}

    def step(self, model: EnsembleModel, obs, act, key) -> StepOutput:
        """One model step for ``obs [N, d]``, ``act [N, a]``."""
        cfg = self.config
        pred = self.predict(model, obs, act)
        k_member, k_noise = jax.random.split(key)
        n = obs.shape[0]
        if cfg.step_mode == "ensemble_mean":
            delta = pred.mean.mean(0)
        else:
            pick = jax.random.randint(k_member, (n,), 0, pred.mean.shape[0])
            rows = jnp.arange(n)
            delta = pred.mean[pick, rows]
            if cfg.step_mode == "sample":
                delta = delta + pred.std[pick, rows] * jax.random.normal(k_noise, delta.shape)
        next_obs = obs + delta
        if cfg.terminate and self.task is not None:
            from mboil_jax.envs.tasks import termination_obs

            terminated = termination_obs(self.task, next_obs, jnp)
        else:
            terminated = jnp.zeros((n,), bool)
        return StepOutput(next_obs, self.uncertainty(pred, cfg.penalty), terminated)

    def rollout(self, model: EnsembleModel, policy_apply, policy_params, start_obs, horizon: int, key) -> Rollout:
        """``lax.scan`` of ``horizon`` steps from ``start_obs [N, d]``.

        ``policy_apply(policy_params, obs [N, d], key) -> (action [N, a], aux pytree)``.
        """

        def body(carry, k):
            obs, alive = carry
            k_pi, k_model = jax.random.split(k)
            act, aux = policy_apply(policy_params, obs, k_pi)
            out = self.step(model, obs, act, k_model)
            valid = alive
            term = jnp.logical_and(out.terminated, alive)
            alive = jnp.logical_and(alive, jnp.logical_not(out.terminated))
            return (out.next_obs, alive), (obs, act, out.next_obs, out.uncertainty, term, valid, aux)

        n = start_obs.shape[0]
        carry = (start_obs, jnp.ones((n,), bool))
        (_, alive), (obs, act, nxt, unc, term, valid, aux) = jax.lax.scan(body, carry, jax.random.split(key, horizon))
        truncated = jnp.zeros_like(term).at[-1].set(alive)
        return Rollout(obs, act, nxt, unc, term, truncated, valid, aux)
