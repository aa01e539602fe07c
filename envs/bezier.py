"""Bézier curves from control points on a time grid: batched over leading axes, differentiable.

Why: the multi-robot tasks parameterise every agent's path by a few control points (theta / phi);
x(t) = sum_i C(n, i) (1 - t)^(n - i) t^i p_i for normalised time t in [0, 1].
"""

from __future__ import annotations

import math

import jax.numpy as jnp


def bernstein_basis(num_points: int, t) -> jnp.ndarray:
    """basis: (steps, num_points); row k = the degree-(num_points - 1) Bernstein weights at t[k]."""
    t = jnp.asarray(t, jnp.float32)[:, None]
    n = num_points - 1
    i = jnp.arange(num_points, dtype=jnp.float32)[None, :]
    binom = jnp.asarray([math.comb(n, k) for k in range(num_points)], jnp.float32)[None, :]
    return binom * jnp.power(1.0 - t, n - i) * jnp.power(t, i)


def bezier(control, t) -> jnp.ndarray:
    """control: (..., points, dim), t: (steps,) in [0, 1] -> curve: (..., steps, dim)."""
    basis = bernstein_basis(control.shape[-2], t)
    return jnp.einsum("kp,...pd->...kd", basis, control)
