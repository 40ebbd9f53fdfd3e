"""benchmarks/weighted_bc_step.py: the matmul FLOP count its floors are computed from."""

import os
import sys

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
import weighted_bc_step  # noqa: E402


def test_dot_flops_counts_matmuls_in_vmapped_scanned_gradients():
    S, B, i, o, steps = 3, 8, 5, 4, 7
    x, w = jnp.ones((S, B, i)), jnp.ones((S, i, o))

    def lane(x, w):
        def body(w, _):
            g = jax.grad(lambda w: jnp.sum(x @ w))(w)  # forward x @ w and x^T dy: 2 matmuls
            return w - 1e-3 * g, None
        return jax.lax.scan(body, w, None, length=steps)[0]

    assert weighted_bc_step.flops(jax.vmap(lane), x, w) == steps * 2 * (2 * S * B * i * o)


def test_dot_flops_refuses_a_while_loop():
    with pytest.raises(ValueError, match="while"):
        weighted_bc_step.flops(lambda x: jax.lax.while_loop(lambda c: c[0] < 3, lambda c: (c[0] + 1, c[1] @ c[1]),
                                                            (0, x))[1], jnp.ones((2, 2)))
