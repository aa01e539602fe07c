"""Smooth stand-ins for min, max, norm and clip, shared by tasks (one home each).

Why: costs built from hard min / max / norms have zero or undefined gradients exactly where the
sampler needs them; these keep every gradient finite (float32, NaN-free at distance 0).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def softmin(x, sharpness: float, axis=None):
    """-(1/b) logsumexp(-b x) over `axis` (all by default): <= min(x), within log(count)/b of it."""
    return -jax.nn.logsumexp(-sharpness * x, axis=axis) / sharpness


def softmax(x, sharpness: float, axis=None):
    """(1/b) logsumexp(b x) over `axis`: >= max(x), within log(count)/b of it."""
    return jax.nn.logsumexp(sharpness * x, axis=axis) / sharpness


SLICED_SUM_MAX = 4  # axes up to this length are summed slice by slice (see square_sum)


def square_sum(x, axis: int = -1):
    """sum(x^2) over `axis`, a short axis (a 2-D or 3-D coordinate) added slice by slice.

    Why: XLA:CPU fuses a reduction over a length-2 minor axis with its consumers (a sigmoid, a
    logsumexp) into unvectorised loops: 2-10x slower than summing by coordinate in the pairwise
    cases of benchmarks/results/short_axis.json (which times pairwise_square_distance, not this
    function); the terms are the same, added in the same order."""
    if x.shape[axis] > SLICED_SUM_MAX:
        return jnp.sum(x * x, axis=axis)
    parts = [jnp.take(x, k, axis=axis) for k in range(x.shape[axis])]
    total = parts[0] * parts[0]
    for p in parts[1:]:
        total = total + p * p
    return total


def pairwise_square_distance(a, b):
    """a: (..., na, d), b: (..., nb, d) -> (..., na, nb) squared distances |a_i - b_j|^2.

    Summed by coordinate from a's and b's own components, never through an (na, nb, d)
    difference array (see square_sum for why)."""
    total = None
    for k in range(a.shape[-1]):
        diff = a[..., :, None, k] - b[..., None, :, k]
        total = diff * diff if total is None else total + diff * diff
    return total


def safe_norm(x, eps: float = 1e-6, axis: int = -1):
    """sqrt(|x|^2 + eps) over `axis`: a Euclidean norm whose gradient stays finite at x = 0."""
    return jnp.sqrt(square_sum(x, axis) + eps)


def softclip(x, lower, upper, sharpness: float):
    """x squashed smoothly into [lo, hi]: lo + softplus(b (x - lo)) / b - softplus(b (x - hi)) / b.

    Identity well inside the interval (up to log(2)/b at its edges), saturating outside it."""
    return (lower + jax.nn.softplus(sharpness * (x - lower)) / sharpness
            - jax.nn.softplus(sharpness * (x - upper)) / sharpness)
