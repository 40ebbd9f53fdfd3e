"""Measured matmul rate at the epoch's own shapes, per matmul precision.

The 32-seed epoch is ~5.6 TFLOP of matmuls (``epoch_time.py``'s ``gflop_per_epoch`` x 32);
its floor on a device is that count divided by the rate the device reaches *at these
shapes*, not its datasheet peak. Shapes (batch = seeds x members where vmapped):

* ``ens_hidden``: the rollout's ensemble hidden layer, [32 x 5, 5000, 200] x [32 x 5, 200, 200]
* ``ppo_hidden``: the actor's / critic's hidden layer on a minibatch, [32, 5000, 256] x [32, 256, 256]
* ``ppo_wgrad``: its weight gradient, [32, 256, 5000] x [32, 5000, 256]
* ``ens_out``: the ensemble's output layer, [32 x 5, 5000, 200] x [32 x 5, 200, 34]

    python benchmarks/gemm_rate.py [--precisions highest BF16_BF16_F32_X9] [--seeds 32]

Last line: JSON ``{precision: {shape: TFLOP/s}}`` plus each product's max relative error
against float64 (``rel_err``).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from epoch_time import rel_err_vs_float64


def shapes(seeds: int):
    return {
        "ens_hidden": (seeds * 5, 5000, 200, 200),
        "ens_out": (seeds * 5, 5000, 200, 34),
        "ppo_hidden": (seeds, 5000, 256, 256),
        "ppo_wgrad": (seeds, 256, 5000, 256),
    }


def rate(b, m, k, n, precision, reps=20):
    """TFLOP/s of a [b, m, k] x [b, k, n] product and its max relative error against float64
    (on the first batch element)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((b, m, k)).astype(np.float32)
    w = (rng.standard_normal((b, k, n)) / np.sqrt(k)).astype(np.float32)
    f = jax.jit(lambda x, w: jnp.einsum("bmk,bkn->bmn", x, w, precision=precision))
    xd, wd = jax.device_put(x), jax.device_put(w)
    err = rel_err_vs_float64(f(xd, wd)[0], x[0], w[0])
    jax.block_until_ready(f(xd, wd))
    ts = []
    for _ in range(3):
        s = time.perf_counter()
        for _ in range(reps):
            y = f(xd, wd)
        jax.block_until_ready(y)
        ts.append((time.perf_counter() - s) / reps)
    t = min(ts)
    return 2 * b * m * k * n / t / 1e12, err, t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--precisions", nargs="*", default=["highest"])
    ap.add_argument("--seeds", type=int, default=32)
    args = ap.parse_args()
    out = {"device": str(jax.devices()[0]), "seeds": args.seeds}
    for p in args.precisions:
        res = {}
        for name, (b, m, k, n) in shapes(args.seeds).items():
            try:
                tf, err, t = rate(b, m, k, n, p)
            except Exception as e:  # an algorithm the backend does not offer
                res[name] = {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"}
                continue
            res[name] = {"tflop_s": round(tf, 2), "ms": round(t * 1e3, 3), "rel_err": float(f"{err:.3g}")}
            print(p, name, res[name], flush=True)
        out[p] = res
    print(json.dumps(out))


if __name__ == "__main__":
    main()
