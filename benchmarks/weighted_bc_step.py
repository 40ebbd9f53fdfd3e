"""Time per step of BC and the weighted-BC methods (DWBC, DemoDICE, ISW-BC) at hopper's
dimensions, seeds vmapped, each method's reference batch and network sizes, against the
floor set by its matmul FLOPs at this machine's measured GEMM rate.

    python benchmarks/weighted_bc_step.py [--seeds 5] [--steps 200]

Each method's jitted ``lax.scan`` of ``--steps`` updates is timed warm (median of 3 calls).
The FLOP count is the matmul FLOPs of the timed computation's jaxpr (every ``dot_general``,
scan bodies times their length) divided by its steps; the rate is a [512, 256] x [256, 256]
float32 GEMM's, measured here. (XLA's ``cost_analysis()`` is not used: it counts the body of a
while loop that survives compilation once or not at all, and reported DemoDICE's step as
2.2 GFLOP where its matmuls are 14.7.)
Last line: JSON ``{method: {"step_ms", "gflop_per_step", "floor_ms", "steps_20k_min"}, "gemm_gflop_per_s", "device"}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

# mboil_jax before jax: importing it sets XLA_FLAGS (mboil_jax/__init__.py) before JAX starts
from mboil_jax.method import weighted_bc as W
from mboil_jax.method.bc import BCConfig, train_bc
from mboil_jax.method.ppo import ActorCritic, PolicyConfig
from mboil_jax.util.provenance import device_name

import jax
import jax.numpy as jnp
import numpy as np


def median_time(fn, *args, reps: int = 3) -> float:
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def dot_flops(jaxpr) -> float:
    """Matmul FLOPs of a jaxpr: 2 x output size x contracted size of every ``dot_general``,
    nested jaxprs included (scan bodies times ``length``). A ``while`` loop (unknown trip
    count) raises."""
    total = 0.0
    for eq in jaxpr.eqns:
        name = eq.primitive.name
        if name == "while":
            raise ValueError("dot_flops: a while loop's trip count is unknown")
        if name == "dot_general":
            (lhs_contract, _), _ = eq.params["dimension_numbers"]
            lhs = eq.invars[0].aval.shape
            total += 2.0 * np.prod(eq.outvars[0].aval.shape) * np.prod([lhs[i] for i in lhs_contract])
        times = eq.params.get("length", 1) if name == "scan" else 1
        for p in eq.params.values():
            for sub in p if isinstance(p, (list, tuple)) else (p,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    total += times * dot_flops(inner)
    return total


def flops(fn, *args) -> float:
    """Matmul FLOPs of ``fn(*args)`` (``dot_flops`` of its jaxpr)."""
    return float(dot_flops(jax.make_jaxpr(fn)(*args).jaxpr))


def gemm_rate() -> float:
    a, b = jnp.ones((512, 256)), jnp.ones((256, 256))
    f = jax.jit(lambda x, y: jax.lax.fori_loop(0, 100, lambda i, z: z @ y * 1e-3, x))
    return 100 * 2 * 512 * 256 * 256 / median_time(f, a, b) / 1e9


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    d, a, ne, ns = 11, 3, 1000, 200_000
    ac = ActorCritic(d, a, PolicyConfig(std_init=0.3))
    S = args.seeds
    data = W.WeightedBCData(
        expert_obs=jnp.asarray(rng.normal(size=(S, ne, d)), jnp.float32),
        expert_act=jnp.asarray(rng.uniform(-1, 1, (S, ne, a)), jnp.float32),
        expert_next=jnp.asarray(rng.normal(size=(S, ne, d)), jnp.float32), expert_count=jnp.full((S,), ne),
        supp_obs=jnp.asarray(rng.normal(size=(ns, d)), jnp.float32),
        supp_act=jnp.asarray(rng.uniform(-1, 1, (ns, a)), jnp.float32),
        supp_next=jnp.asarray(rng.normal(size=(ns, d)), jnp.float32),
        init_obs=jnp.asarray(rng.normal(size=(2000, d)), jnp.float32),
        obs_mean=jnp.zeros(d), obs_std=jnp.ones(d))
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(S))
    rate = gemm_rate()
    out = {}
    for name in ("bc", *W.METHODS):
        if name == "bc":
            cfg = BCConfig(steps=args.steps)
            run = jax.jit(jax.vmap(lambda k, o, x: train_bc(ac, cfg, k, o, x)[0]))
            call = (keys, data.expert_obs, data.expert_act)
        else:
            wbc = W.WeightedBC(ac, dataclasses.replace(W.METHODS[name], steps=args.steps))
            run = jax.jit(jax.vmap(lambda k, dd, w=wbc: w.train(k, dd)[0], in_axes=(0, W.LANE_AXES)))
            call = (keys, data)
        t = median_time(run, *call) / args.steps
        gf = flops(run, *call) / args.steps / 1e9  # the init has no matmuls
        out[name] = {"step_ms": round(1e3 * t, 2), "gflop_per_step": round(gf, 3),
                     "floor_ms": round(1e3 * gf / rate, 2), "steps_20k_min": round(20_000 * t / 60, 1)}
        print(name, out[name], flush=True)
    print(json.dumps({**out, "seeds": S, "gemm_gflop_per_s": round(rate, 1), "device": device_name()}))


if __name__ == "__main__":
    main()
