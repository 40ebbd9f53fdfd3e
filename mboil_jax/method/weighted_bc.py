"""Offline imitation from a few demonstrations plus reward-free supplementary data by
discriminator-weighted behavioural cloning: DWBC, DemoDICE and ISW-BC.

Each method trains from the datasets alone (no model, no environment): a discriminator
(DemoDICE: and a value network nu) on expert vs union samples, and the actor by BC on the
union (DWBC: on both sources) with per-sample weights from the discriminator. The union is
the supplementary data plus the lane's expert subset. One ``update(state, data, key)`` per
step, ``lax.scan``-ned by ``train``; ``train`` is pure and vmappable over seeds (the
supplementary arrays are shared, the expert subset is per lane).

The actor is BC's (``ppo.ActorCritic``: Gaussian, its mean evaluated), so the methods differ
from BC in their weights only; the discriminators see states normalised by the
supplementary data's mean and std (std + 1e-3), as the reference codes do. Losses follow
the reference code (see ``METHODS`` and the README's algorithms table):

* DWBC (Xu et al. 2022, ryanxhr/DWBC ``algos/DWBC.py``): d(s, a, log pi) in [0.1, 0.9];
  L_d = -E_e log d - E_o log(1 - d) (with ``pu``: eta E_e[-log d + log(1 - d)] - E_o log(1 - d));
  L_pi = alpha E_e[-log pi] - E_e[-log pi (eta / (d (1 - d)) + 1)] + E_o[-log pi (1 / (1 - d) - 1)],
  d_o set to 0 below 0.5.
* DemoDICE (Kim et al. 2022, geon-hyeong/imitation-dice ``demodice.py``): cost c(s, a) with a
  gradient penalty; r = -log(1 / (sigmoid(c) + 1e-3) - 1 + 1e-3); A = r + gamma nu(s') - nu(s);
  L_nu = (1 + alpha) logsumexp(A / (1 + alpha)) + (1 - gamma) E nu(s0) + 1e-4 E ||grad nu||^2;
  w = exp(A / (1 + alpha)) / mean; L_pi = -E_U[w log pi].
* ISW-BC (Li et al. 2023, liziniu/ISWBC ``mujoco/iswbc.py``): the same discriminator with
  gradient penalty 1.0; w = 1 / (1 / (sigmoid(c) + 1e-3) - 1 + 1e-3) (about d / (1 - d));
  L_pi = -E_U[w log pi].
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mboil_jax.method.lanes import LaneTraining
from mboil_jax.method.networks import MLP
from mboil_jax.method.ppo import EXPERT_ACTION_CLIP, ActorCritic, PolicyParams

EPS_W = 1e-3
"""the reference codes' guard in log(1 / (D + eps) - 1 + eps)"""


@dataclasses.dataclass(frozen=True)
class WeightedBCConfig:
    """One method's hyperparameters (defaults: the reference code's, see ``METHODS``)."""

    method: str = "dwbc"
    steps: int = 20000
    """Adam steps (the trainer's --bc-steps: the same budget as BC)"""
    batch: int = 256
    """samples per source per step (expert, union)"""
    lr: float = 3e-4
    hidden: tuple[int, ...] = (256, 256)
    """discriminator / nu hidden layers (ReLU)"""
    alpha: float = 7.5
    """DWBC: weight of the expert BC term; DemoDICE: the KL regulariser"""
    eta: float = 0.5
    """DWBC: the expert share in positive-unlabeled learning"""
    pu: bool = False
    """DWBC: positive-unlabeled discriminator loss (the reference's mixed-data runs: off)"""
    actor_weight_decay: float = 0.0
    """L2 on the actor's weights added to its gradient (DWBC: 1e-3, PyTorch Adam's weight_decay)"""
    gamma: float = 0.99
    disc_gp: float = 0.0
    """gradient penalty on the discriminator (DemoDICE 0.1, ISW-BC 1.0)"""
    nu_gp: float = 1e-4
    """DemoDICE: gradient penalty on nu"""


METHODS: dict[str, WeightedBCConfig] = {
    # ryanxhr/DWBC main_setting_demodice.py (the mixed expert + random protocol): alpha 7.5,
    # eta 0.5, PU off, Adam 3e-4 with weight decay 1e-3 on the policy, 256 + 256 per step
    "dwbc": WeightedBCConfig("dwbc", alpha=7.5, eta=0.5, pu=False, actor_weight_decay=1e-3),
    # geon-hyeong/imitation-dice config/default_config.py: alpha 0.1, gamma 0.99, gradient
    # penalties (0.1, 1e-4), Adam 3e-4, batch 512
    "demodice": WeightedBCConfig("demodice", batch=512, alpha=0.1, disc_gp=0.1, nu_gp=1e-4),
    # liziniu/ISWBC run scripts: grad_reg_coef 1.0, Adam 3e-4, 256 + 256 per step, tau 0
    "iswbc": WeightedBCConfig("iswbc", disc_gp=1.0),
}


class WeightedBCData(NamedTuple):
    """A lane's data. Expert arrays are zero-padded; only their first ``expert_count`` rows count.

    expert_obs / expert_act / expert_next ``[Ne, d] / [Ne, a] / [Ne, d]``, expert_count ``[]``;
    supp_obs / supp_act / supp_next ``[Ns, d] / [Ns, a] / [Ns, d]`` (shared by every lane);
    init_obs ``[Ni, d]`` (the supplementary data's episode starts: DemoDICE's s0);
    obs_mean / obs_std ``[d]`` (the discriminators' normaliser).
    """

    expert_obs: jax.Array
    expert_act: jax.Array
    expert_next: jax.Array
    expert_count: jax.Array
    supp_obs: jax.Array
    supp_act: jax.Array
    supp_next: jax.Array
    init_obs: jax.Array
    obs_mean: jax.Array
    obs_std: jax.Array


class Nets(struct.PyTreeNode):
    policy: PolicyParams
    disc: dict
    nu: dict


class WeightedBCState(struct.PyTreeNode):
    nets: Nets
    opt_state: optax.OptState


class Sample(NamedTuple):
    """One step's minibatches: expert (obs, act, next) ``[B, .]``, union (obs, act, next)
    ``[B, .]``, initial states ``[B, d]`` and the mixing coefficients ``u [B, 1]``."""

    e_obs: jax.Array
    e_act: jax.Array
    e_next: jax.Array
    u_obs: jax.Array
    u_act: jax.Array
    u_next: jax.Array
    s0: jax.Array
    mix: jax.Array
    perm: jax.Array


class WeightedBC:
    """The networks of one method (static) and its pure ``init`` / ``update`` / ``train``."""

    def __init__(self, ac: ActorCritic, cfg: WeightedBCConfig):
        if cfg.method not in METHODS:
            raise ValueError(f"unknown weighted-BC method {cfg.method!r}: expected one of {sorted(METHODS)}")
        self.ac, self.cfg = ac, cfg
        self.disc_net = MLP(cfg.hidden, 1, "relu")
        self.nu_net = MLP(cfg.hidden, 1, "relu")
        decay = optax.masked(optax.add_decayed_weights(cfg.actor_weight_decay),
                             lambda n: Nets(policy=jax.tree_util.tree_map(lambda _: True, n.policy),
                                            disc=jax.tree_util.tree_map(lambda _: False, n.disc),
                                            nu=jax.tree_util.tree_map(lambda _: False, n.nu)))
        self.opt = optax.chain(decay, optax.adam(cfg.lr)) if cfg.actor_weight_decay else optax.adam(cfg.lr)

    # -------------------------------------------------------------- networks
    def disc_in(self, data: WeightedBCData, obs, act, logp_dims=None):
        """The discriminator's input ``[B, d + a (+ a)]``: normalised states, actions and (DWBC)
        the actor's per-dimension log-probability of the action."""
        x = [(obs - data.obs_mean) / data.obs_std, act]
        if self.cfg.method == "dwbc":
            x.append(logp_dims)
        return jnp.concatenate(x, -1)

    def logp_dims(self, params: PolicyParams, obs, act):
        """Per action dimension Gaussian log-density ``[B, a]`` of ``act`` (clipped as BC's)."""
        act = jnp.clip(act, -EXPERT_ACTION_CLIP, EXPERT_ACTION_CLIP)
        mean, std = self.ac.dist(params, obs)
        return -0.5 * ((act - mean) / std) ** 2 - jnp.log(std) - 0.5 * jnp.log(2 * jnp.pi)

    def init(self, key, data: WeightedBCData) -> WeightedBCState:
        kp, kd, kn = jax.random.split(key, 3)
        d, a = data.expert_obs.shape[-1], data.expert_act.shape[-1]
        din = d + a + (a if self.cfg.method == "dwbc" else 0)
        nets = Nets(policy=self.ac.init(kp), disc=self.disc_net.init(kd, jnp.zeros((1, din))),
                    nu=self.nu_net.init(kn, jnp.zeros((1, d))))
        return WeightedBCState(nets=nets, opt_state=self.opt.init(nets))

    def sample(self, data: WeightedBCData, key) -> Sample:
        """Expert rows uniformly from the first ``expert_count``; union rows uniformly from the
        supplementary rows followed by the expert subset."""
        ke, ku, k0, km, kp = jax.random.split(key, 5)
        B = self.cfg.batch
        ns = data.supp_obs.shape[0]
        ie = jax.random.randint(ke, (B,), 0, data.expert_count)
        iu = jax.random.randint(ku, (B,), 0, ns + data.expert_count)
        from_e = iu >= ns
        js, je = jnp.minimum(iu, ns - 1), jnp.clip(iu - ns, 0, data.expert_obs.shape[0] - 1)

        def union(supp, exp):
            return jnp.where(from_e[:, None], exp[je], supp[js])

        return Sample(e_obs=data.expert_obs[ie], e_act=data.expert_act[ie], e_next=data.expert_next[ie],
                      u_obs=union(data.supp_obs, data.expert_obs), u_act=union(data.supp_act, data.expert_act),
                      u_next=union(data.supp_next, data.expert_next),
                      s0=data.init_obs[jax.random.randint(k0, (B,), 0, data.init_obs.shape[0])],
                      mix=jax.random.uniform(km, (B, 1)), perm=jax.random.permutation(kp, B))

    # -------------------------------------------------------------- losses
    def loss(self, nets: Nets, data: WeightedBCData, s: Sample):
        """The method's total loss (the networks' losses on disjoint parameters) and metrics."""
        return {"dwbc": self.dwbc_loss, "demodice": self.demodice_loss, "iswbc": self.iswbc_loss}[
            self.cfg.method](nets, data, s)

    def logit(self, disc, x):
        return self.disc_net.apply(disc, x)[..., 0]

    def cost_gp(self, disc, data: WeightedBCData, s: Sample):
        """DemoDICE / ISW-BC gradient penalty on g(x) = log(1 / (sigmoid(c(x)) + eps) - 1 + eps)
        at x = u x_E + (1 - u) x_U and u x_U' + (1 - u) x_U (x_U' the union batch shuffled)."""
        xe, xu = self.disc_in(data, s.e_obs, s.e_act), self.disc_in(data, s.u_obs, s.u_act)
        x = jnp.concatenate([s.mix * xe + (1 - s.mix) * xu, s.mix * xu[s.perm] + (1 - s.mix) * xu])

        # rows are independent, so the gradient of the sum is every row's own gradient (one
        # batched backward pass instead of a vmap of per-row ones)
        grads = jax.grad(lambda xs: jnp.sum(self.g_of_logit(self.logit(disc, xs))))(x)
        return jnp.mean((jnp.linalg.norm(grads + 1e-8, axis=-1) - 1.0) ** 2)

    @staticmethod
    def g_of_logit(c):
        """log(1 / (D + eps) - 1 + eps), D = sigmoid(c): about -log(D / (1 - D))."""
        return jnp.log(1.0 / (jax.nn.sigmoid(c) + EPS_W) - 1.0 + EPS_W)

    def minimax_disc_loss(self, disc, data, s):
        ce = self.logit(disc, self.disc_in(data, s.e_obs, s.e_act))
        cu = self.logit(disc, self.disc_in(data, s.u_obs, s.u_act))
        return jnp.mean(jax.nn.softplus(-ce)) + jnp.mean(jax.nn.softplus(cu)), ce, cu

    def bc_nll(self, policy, obs, act):
        """-log pi(a | s) per sample ``[B]``."""
        return -jnp.sum(self.logp_dims(policy, obs, act), -1)

    def dwbc_loss(self, nets: Nets, data, s):
        cfg = self.cfg
        lp_e = self.logp_dims(nets.policy, s.e_obs, s.e_act)
        lp_o = self.logp_dims(nets.policy, s.u_obs, s.u_act)
        d_e = jnp.clip(jax.nn.sigmoid(self.logit(nets.disc, self.disc_in(data, s.e_obs, s.e_act,
                                                                            jax.lax.stop_gradient(lp_e)))), 0.1, 0.9)
        d_o = jnp.clip(jax.nn.sigmoid(self.logit(nets.disc, self.disc_in(data, s.u_obs, s.u_act,
                                                                            jax.lax.stop_gradient(lp_o)))), 0.1, 0.9)
        if cfg.pu:
            d_loss = cfg.eta * jnp.mean(-jnp.log(d_e) + jnp.log(1 - d_e)) + jnp.mean(-jnp.log(1 - d_o))
        else:
            d_loss = -jnp.mean(jnp.log(d_e)) - jnp.mean(jnp.log(1 - d_o))
        de, do = jax.lax.stop_gradient(d_e), jax.lax.stop_gradient(d_o)
        do = jnp.where(do < 0.5, 0.0, do)
        nll_e, nll_o = -jnp.sum(lp_e, -1), -jnp.sum(lp_o, -1)
        pi_loss = (cfg.alpha * jnp.mean(nll_e) - jnp.mean(nll_e * (cfg.eta / (de * (1 - de)) + 1))
                   + jnp.mean(nll_o * (1 / (1 - do) - 1)))
        return d_loss + pi_loss, {"disc_loss": d_loss, "policy_loss": pi_loss, "d_expert": jnp.mean(d_e),
                                  "d_union": jnp.mean(d_o), "weight_union": jnp.mean(1 / (1 - do) - 1)}

    def demodice_loss(self, nets: Nets, data, s):
        cfg = self.cfg
        d_loss, ce, cu = self.minimax_disc_loss(nets.disc, data, s)
        c_loss = d_loss + (cfg.disc_gp * self.cost_gp(nets.disc, data, s) if cfg.disc_gp else 0.0)
        r = -self.g_of_logit(jax.lax.stop_gradient(cu))
        norm = lambda o: (o - data.obs_mean) / data.obs_std  # noqa: E731

        def nu(o):
            return self.nu_net.apply(nets.nu, norm(o))[..., 0]

        adv = r + cfg.gamma * nu(s.u_next) - nu(s.u_obs)
        z = jnp.concatenate([s.u_obs, s.mix * s.e_obs + (1 - s.mix) * s.u_obs,
                             s.mix * s.e_next + (1 - s.mix) * s.u_next])
        nu_loss = (1 + cfg.alpha) * jax.nn.logsumexp(adv / (1 + cfg.alpha)) + (1 - cfg.gamma) * jnp.mean(nu(s.s0))
        if cfg.nu_gp:
            nu_grad = jax.grad(lambda zs: jnp.sum(nu(zs)))(z)  # per row (rows independent)
            nu_loss = nu_loss + cfg.nu_gp * jnp.mean(jnp.sum(nu_grad ** 2, -1))
        w = jnp.exp(jax.lax.stop_gradient(adv) / (1 + cfg.alpha))
        w = w / jnp.mean(w)
        pi_loss = jnp.mean(w * self.bc_nll(nets.policy, s.u_obs, s.u_act))
        return c_loss + nu_loss + pi_loss, {"disc_loss": d_loss, "nu_loss": nu_loss, "policy_loss": pi_loss,
                                            "d_expert": jnp.mean(jax.nn.sigmoid(ce)),
                                            "d_union": jnp.mean(jax.nn.sigmoid(cu)), "weight_max": jnp.max(w)}

    def iswbc_loss(self, nets: Nets, data, s):
        d_loss, ce, cu = self.minimax_disc_loss(nets.disc, data, s)
        c_loss = d_loss + (self.cfg.disc_gp * self.cost_gp(nets.disc, data, s) if self.cfg.disc_gp else 0.0)
        w = jnp.exp(-self.g_of_logit(jax.lax.stop_gradient(cu)))
        pi_loss = jnp.mean(w * self.bc_nll(nets.policy, s.u_obs, s.u_act))
        return c_loss + pi_loss, {"disc_loss": d_loss, "policy_loss": pi_loss, "d_expert": jnp.mean(jax.nn.sigmoid(ce)),
                                  "d_union": jnp.mean(jax.nn.sigmoid(cu)), "weight_union": jnp.mean(w)}

    # -------------------------------------------------------------- training
    def update(self, state: WeightedBCState, data: WeightedBCData, key):
        """One Adam step of every network: ``(state, data, key) -> (state, metrics)``."""
        s = self.sample(data, key)
        (_, metrics), grads = jax.value_and_grad(self.loss, has_aux=True)(state.nets, data, s)
        upd, opt_state = self.opt.update(grads, state.opt_state, state.nets)
        return WeightedBCState(nets=optax.apply_updates(state.nets, upd), opt_state=opt_state), metrics

    def advance(self, key, state: WeightedBCState, data: WeightedBCData, start, num: int):
        """Updates ``start .. start + num - 1`` of ``cfg.steps`` (``num`` static): update i uses the
        i-th of ``cfg.steps`` keys split from the lane's ``key``, so any division into chunks gives
        the result of ``train``. Returns (state, metrics ``{name: [num]}``)."""
        keys = jax.random.split(jax.random.split(key)[1], self.cfg.steps)
        return jax.lax.scan(lambda st, k: self.update(st, data, k), state,
                            jax.lax.dynamic_slice_in_dim(keys, start, num))

    def train(self, key, data: WeightedBCData):
        """``cfg.steps`` updates from a fresh init: (policy params, metrics ``{name: [steps]}``)."""
        state = self.init(jax.random.split(key)[0], data)
        state, metrics = self.advance(key, state, data, 0, self.cfg.steps)
        return state.nets.policy, metrics


def lane_data(subsets, supplementary):
    """``WeightedBCData`` with a leading lane axis on the expert fields only (the
    supplementary fields shared): expert subsets zero-padded (``lanes.pad_stack``); the
    discriminators' normaliser and the initial states from the supplementary dataset
    (``data.Dataset``)."""
    import numpy as np

    from mboil_jax.method.lanes import pad_stack

    eo, cnt = pad_stack([s.observations for s in subsets])
    ea, _ = pad_stack([s.actions for s in subsets])
    en, _ = pad_stack([s.next_observations for s in subsets])
    ep = supplementary.episode
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    obs = supplementary.observations
    return WeightedBCData(expert_obs=eo, expert_act=ea, expert_next=en, expert_count=jnp.asarray(cnt, jnp.int32),
                          supp_obs=jnp.asarray(obs), supp_act=jnp.asarray(supplementary.actions),
                          supp_next=jnp.asarray(supplementary.next_observations), init_obs=jnp.asarray(obs[starts]),
                          obs_mean=jnp.asarray(obs.mean(0)), obs_std=jnp.asarray(obs.std(0) + 1e-3))


LANE_AXES = WeightedBCData(expert_obs=0, expert_act=0, expert_next=0, expert_count=0, supp_obs=None, supp_act=None,
                           supp_next=None, init_obs=None, obs_mean=None, obs_std=None)
"""``vmap`` axes of ``lane_data``'s result"""


def one_lane(data: WeightedBCData, lane: int = 0) -> WeightedBCData:
    """Lane ``lane`` of ``lane_data``'s result: the expert fields indexed, the shared ones as they are."""
    return jax.tree_util.tree_map(lambda x, ax: x if ax is None else x[lane], data, LANE_AXES,
                                  is_leaf=lambda x: x is None)


def lanes_training(ac: ActorCritic, method: str, subsets, seeds, supplementary, steps: int) -> LaneTraining:
    """``method`` (a ``METHODS`` key) for every seed (lane) on its expert subset and the shared
    supplementary data, vmapped, in chunks of steps. Seed s trains with key ``PRNGKey(s + 20000)``."""
    import numpy as np

    wbc = WeightedBC(ac, dataclasses.replace(METHODS[method], steps=steps))
    data = lane_data(subsets, supplementary)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(list(seeds)) + 20_000)
    init = jax.jit(jax.vmap(lambda k, dt: wbc.init(jax.random.split(k)[0], dt), in_axes=(0, LANE_AXES)))
    advance = jax.jit(jax.vmap(lambda k, st, dt, start, num: wbc.advance(k, st, dt, start, num),
                               in_axes=(0, 0, LANE_AXES, None, None)), static_argnums=4)

    def record(last):
        return {"steps": steps, "final_metrics": {k: np.asarray(x).tolist() for k, x in last.items()}}

    return LaneTraining(steps=steps, init=lambda: init(keys, data),
                        advance=lambda st, start, num: advance(keys, st, data, jnp.asarray(start, jnp.int32), num),
                        policy=lambda st: st.nets.policy, record=record)


def train_seeds(ac: ActorCritic, method: str, subsets, seeds, supplementary, steps: int):
    """``method`` for every seed, vmapped, in one call (``lanes_training``): (stacked policy
    params, metrics ``{name: [S, steps]}``)."""
    t = lanes_training(ac, method, subsets, seeds, supplementary, steps)
    state, metrics = t.advance(t.init(), 0, steps)
    return t.policy(state), metrics
